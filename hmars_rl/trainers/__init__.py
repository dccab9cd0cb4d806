"""hmars_rl.trainers."""
