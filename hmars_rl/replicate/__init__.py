"""``hmars replicate``: every comparison of the paper's section 4 in simulation, one report
(docs/REPLICATE.md)."""

from hmars_rl.replicate.runner import ReplicateConfig, expected_seconds, run_replicate

__all__ = ["ReplicateConfig", "expected_seconds", "run_replicate"]
