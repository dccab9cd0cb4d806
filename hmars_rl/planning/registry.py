"""Importing this module registers every planner with :func:`hmars_rl.planning.make_planner`."""

from hmars_rl.planning import baselines, hmars, lhmoa, mars, oracle  # noqa: F401
