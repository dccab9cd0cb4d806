"""hmars_rl.analysis."""
