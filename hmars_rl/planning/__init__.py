"""hmars_rl.planning."""
