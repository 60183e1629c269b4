"""Design studies: a grid or random sample of network, controller and vehicle parameters, each point a
deterministic virtual-time run, run as pure tasks on Dask distributed (see :mod:`canhil.study.runner`)."""
