"""Optimisers and the GA loop: the paper's GA, evosax strategies, the batched evaluator, the
generation loop with its checkpoints, and the stall watchdog."""
