"""How a run is kept: the training loop (``runner``), its folder and lock (``rundir``),
checkpoints (``checkpoint``), JSON and figures (``report``), signals (``interrupts``,
``starting``), TensorBoard (``tensorboard_log``), Ray workers (``distributed``), what a run is
made of (``identity``) and the commands' shared parser (``cli``)."""
