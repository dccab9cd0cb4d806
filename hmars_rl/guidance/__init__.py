"""hmars_rl.guidance."""
