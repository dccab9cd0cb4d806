"""hmars_rl.export."""
