"""hmars_rl.world."""
