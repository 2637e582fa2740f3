"""Files on disk: the writing side (store: atomic writes, archives, locks) and the reading side
(runs: every file of an experiment directory, free of JAX)."""
