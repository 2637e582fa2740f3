"""Many conditions at once: the paper's protocol and parameter sweeps."""
