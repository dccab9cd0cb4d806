"""The rationale of a recommendation: why this target, and what the alternatives were worth.

Built from the :class:`~hmars_rl.planning.base.Decision` and the shared belief only. The
target's ``expected_targets`` is its mass (:func:`hmars_rl.guidance.heatmap.target_cells`);
``distance`` is the shown path's length. Each alternative lists its value in the decision's
units, its mass, its straight-line distance and the margin by which the shown target beats it.

**Justification type**, after Luebbers, Tabrez, Ruvane and Hayes ("Autonomous Justification for
Enabling Explainable Decision Support in Human-Robot Teaming", RSS 2023), on two axes (our
reading of their counterfactual justification types; the exact wording is ours):

* *basis*: ``policy`` justifies by the planner's values ("worth 1.23, the next best 0.82");
  ``environment`` by the state of the world the human can check on the map ("holds 1.41
  expected mines"). ``guidance.justification: auto`` takes ``environment`` when the stream
  shows a heatmap this step (the claim can be checked on it) and ``policy`` otherwise.
* *scope*: ``global`` when the choice was among regions of the whole map (phase 2) or all
  cells (a flat planner); ``local`` in phases 1 and 3 and for defusing.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from hmars_rl.guidance.heatmap import target_cells
from hmars_rl.guidance.stability import Recommendation, StabilityEvent, matches
from hmars_rl.planning.base import Alternative, Decision
from hmars_rl.world import World
from hmars_rl.world.paths import path_cost


def value_unit(phase) -> str:
    """What a decision's value means, by phase (H-MARS units; other planners: their own)."""
    if phase == 2:
        return "expected targets in the region minus the travel penalty"
    if phase in (1, 3):
        return "discounted expected targets (cell MDP value)"
    return "planner's own units"


def _mass(world: World, p_free: np.ndarray, cell, region, confirm_radius: float) -> float:
    return float(p_free[target_cells(world, target_cell=cell, region=region, confirm_radius=confirm_radius)].sum())


def _straight_m(world: World, pos: tuple[int, int], cell) -> Optional[float]:
    if cell is None:
        return None
    return math.hypot(cell[0] - pos[0], cell[1] - pos[1]) * world.grid.cell_size_m


def _alternative(world: World, alt: Alternative, p_free: np.ndarray, pos: tuple[int, int], confirm_radius: float,
                 chosen_value: float, n_levels: int, family: str) -> dict:
    region = cell = None
    level = None
    if alt.target_cell is not None and family != "region":
        cell = (int(alt.target_cell[0]), int(alt.target_cell[1]))
        mass = _mass(world, p_free, cell, None, confirm_radius)
        where = cell
    elif alt.target_region is not None:
        level = int(alt.details.get("level", n_levels - 1)) % n_levels
        region = int(alt.target_region)
        mass = _mass(world, p_free, None, (level, region), confirm_radius)
        where = tuple(int(x) for x in world.grid.cells[world.hierarchy.levels[level].medoid[region]])
    else:
        mass, where = 0.0, None
    return {"cell": None if cell is None else list(cell), "region": region, "level": level, "value": float(alt.value),
            "expected_targets": mass, "straight_line_m": _straight_m(world, pos, where),
            "margin": float(chosen_value - alt.value)}


def _fmt_cell(cell) -> str:
    return f"({cell[0]}, {cell[1]})"


def _sentence(rec: Recommendation, basis: str, target_mass: float, dist_m: float, alts: list[dict],
              event: StabilityEvent, margin_needed: Optional[float]) -> str:
    d = rec.decision
    if rec.family == "defuse":
        return f"Confirmed mine at {_fmt_cell(rec.target_cell)}: defuse it."
    if d.values.get("no_reward") or (rec.family == "cell" and len(rec.path) <= 1 and target_mass <= 0):
        return "Nothing left to find within reach: hold position."
    a = alts[0] if alts else None
    name_a = ""
    if a is not None:
        name_a = f"region {a['region']}" if a["cell"] is None else _fmt_cell(a["cell"])
    if rec.family == "region":
        k = rec.region_key[1] if rec.region_key else rec.target_region
        environment = f"Region {k} holds {target_mass:.2f} expected mines, {dist_m:.0f} m away"
        policy, nothing = f"Going to region {k} is worth {rec.value:.2f} (expected mines minus travel)", \
            "no other region comes close"
    else:
        where = _fmt_cell(rec.target_cell) if rec.target_cell else "here"
        environment = f"Cell {where}, {dist_m:.0f} m away: {target_mass:.2f} expected mines within reach of it"
        policy, nothing = f"Cell {where} is worth {rec.value:.2f}", "no alternative was found"
    lead = "next best" if a is None or a["margin"] >= 0 else "also considered"  # < 0: the target was held
    if basis == "environment":
        text = environment + (f"; {lead} {name_a}: {a['expected_targets']:.2f}." if a else ".")
    else:
        text = policy + (f"; {lead} {name_a}: {a['value']:.2f}." if a else f"; {nothing}.")
    if event.held and event.value_held is not None and margin_needed is not None:
        gain = event.value_new - event.value_held
        text += f" Kept: the new option is {gain:.2f} better, a switch needs {margin_needed:.2f}."
    return text


def build_rationale(world: World, p_free: np.ndarray, rec: Recommendation, decision: Decision,
                    event: StabilityEvent, *, position: tuple[int, int], confirm_radius: float, basis: str,
                    n_alternatives: int, match_radius: float = 1.5, margin_needed: Optional[float] = None) -> dict:
    """The rationale of the shown recommendation ``rec`` (see the module docstring).

    :param decision: this step's decision (when ``event.held``, its own target is listed first
        among the alternatives, with its value).
    :param basis: ``policy`` or ``environment``.
    """
    n_levels = len(world.hierarchy.levels)
    mass = _mass(world, p_free, rec.target_cell, rec.region_key if rec.family == "region" else None, confirm_radius)
    dist = path_cost(rec.path)
    alts: list[Alternative] = []
    if event.held:
        alts.append(Alternative(value=float(decision.value), target_cell=decision.target_cell,
                                target_region=decision.values.get("region", decision.target_region)
                                if decision.phase == 2 else decision.target_region,
                                details={"level": decision.values["level"]} if "level" in decision.values else {}))
    alts += [a for a in decision.alternatives if not matches(rec, a, match_radius, n_levels)]
    entries = [_alternative(world, a, p_free, position, confirm_radius, rec.value, n_levels, rec.family)
               for a in alts[:n_alternatives]]
    scope = "global" if rec.family == "region" or rec.phase == "flat" else "local"
    if rec.family == "defuse":
        basis = "environment"
    cell_m = world.grid.cell_size_m
    text = _sentence(rec, basis, mass, dist * cell_m, entries, event, margin_needed)
    return {
        "target": {"cell": None if rec.target_cell is None else list(rec.target_cell),
                   "region": rec.region_key[1] if rec.region_key else rec.target_region,
                   "level": rec.region_key[0] if rec.region_key else n_levels - 1,
                   "expected_targets": mass, "distance_cells": dist, "distance_m": dist * cell_m},
        "value": float(rec.value),
        "value_unit": value_unit(rec.phase),
        "alternatives": entries,
        "justification": {"basis": basis, "scope": scope, "text": text},
    }

