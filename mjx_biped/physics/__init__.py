"""The simulated world: bodies (morphology), the MJCF model, terrain, the controller, the
MJX backends, the batched rollout and the native float64 replay."""
