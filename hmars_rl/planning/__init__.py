"""Tabular planners (teacher and baselines): MARS, H-MARS, LH-MOA*, greedy, lawnmower, random, oracle."""

from hmars_rl.planning.base import PLANNERS, Alternative, Decision, Planner, make_planner, register

__all__ = ["PLANNERS", "Alternative", "Decision", "Planner", "make_planner", "register"]
