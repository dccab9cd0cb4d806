"""Running episodes: one planner or learned team with simulated humans and hooks, on a batch-1 core."""
