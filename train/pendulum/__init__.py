"""A torchfield controller evolved on Gymnasium's ``Pendulum-v1`` (``python -m train.pendulum``)."""
