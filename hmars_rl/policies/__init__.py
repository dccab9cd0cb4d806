"""hmars_rl.policies."""
