"""hmars_rl.envs."""
