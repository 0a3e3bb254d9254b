"""Batched, differentiable plants (see issue 3)."""
