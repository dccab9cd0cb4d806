"""hmars_rl: hierarchical multi-agent RL for human-robot search teams (H-MARS)."""

__version__ = "0.1.0"
