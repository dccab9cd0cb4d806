"""hmars_rl.evaluation."""
