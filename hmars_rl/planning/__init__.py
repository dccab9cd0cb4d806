"""Tabular planners (teacher and baselines): MARS, H-MARS, LH-MOA*, greedy, lawnmower, random, oracle."""

from hmars_rl.planning.base import (
    PLANNER_MODULES,
    PLANNERS,
    Alternative,
    Decision,
    Planner,
    make_planner,
    planner_class,
    register,
)

__all__ = ["PLANNER_MODULES", "PLANNERS", "Alternative", "Decision", "Planner", "make_planner", "planner_class", "register"]
