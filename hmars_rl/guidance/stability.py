"""Stable recommendations: hysteresis on the target a human is shown, and switch counts.

MARS's users disliked sudden path changes. A :class:`Stabiliser` keeps one human's current
recommendation (its *held* target) and, at each step, compares it with the new
:class:`~hmars_rl.planning.base.Decision`:

* **same target** (same region in phase 2; target cells within ``match_radius_cells``
  otherwise): nothing changes; the held path is kept (re-routed only if the human left it).
* the held target was **reached** (the human stands on it; for phase 2, is inside the
  region), the new or the held one is a **defuse**, or there was no held one: the new one is
  adopted, and this is not a switch.
* otherwise the new one replaces the held one only when it is **better by the margin**:
  ``v_new > v_held + max(switch_margin * |v_held|, switch_margin_abs)``.

``v_new`` is ``Decision.value``. ``v_held`` is the held target's value *in the same decision*,
so both are in the planner's units for the same belief and the same position: the value of
the alternative that matches the held target (same rule as "same target"); if none matches,
the smallest listed alternative's value (the alternatives are the best options not taken,
best first, so the held one is worth at most that: an upper bound, which makes keeping it
conservative). Values of the two families are not comparable (phase 2: expected targets minus
a travel penalty; phases 1, 3 and flat: discounted cell values), so a change of family
(phase 2 <-> cell phases) switches at once, and so does a decision that lists no alternatives
(nothing rates the held target). Each adoption is recorded with its reason.

A **switch** is a change of the shown target while the previous one was neither reached nor a
defuse: the sudden path changes users disliked. A **path change** is any step at which the
human, still on the previous path, is shown a path that is not the rest of it (a switch, or
a new route to the same target), under the same exceptions. ``raw_switches`` and
``raw_path_changes`` count the same on the decisions as they came (no hysteresis), for
comparison.
"""

from __future__ import annotations

import collections
import dataclasses
from typing import Optional

import numpy as np

from hmars_rl.planning.base import Alternative, Decision
from hmars_rl.world.paths import advance_path
from hmars_rl.world import World

#: Reasons an adoption can have; the first three are not switches.
REASONS = ("first", "reached", "defuse", "better", "family", "unrated", "stale", "off")


@dataclasses.dataclass
class Recommendation:
    """The target (and the path there) a human is shown.

    :ivar family: ``"region"`` (phase 2), ``"cell"`` (phases 1, 3, flat) or ``"defuse"``.
    :ivar region_key: ``(level, region id)`` of a phase-2 target, else ``None``.
    :ivar path: (K, 2) cells from the human's cell to the target.
    :ivar value: its value in the decision's units, as last rated.
    :ivar since: the step it was adopted.
    :ivar decision: the decision it was adopted from.
    """

    family: str
    phase: object
    target_cell: Optional[tuple[int, int]]
    target_region: Optional[int]
    region_key: Optional[tuple[int, int]]
    path: np.ndarray
    value: float
    since: int
    decision: Decision

    @classmethod
    def from_decision(cls, d: Decision, t: int, n_levels: int) -> "Recommendation":
        if d.values.get("defuse"):
            family = "defuse"
        elif d.phase == 2:
            family = "region"
        else:
            family = "cell"
        key = None
        if family == "region":
            level = int(d.values.get("level", n_levels - 1)) % n_levels
            region = d.values.get("region", d.target_region)
            key = (level, int(region)) if region is not None else None
        cell = None if d.target_cell is None else (int(d.target_cell[0]), int(d.target_cell[1]))
        path = np.asarray(d.path, dtype=np.int64).reshape(-1, 2)
        return cls(family, d.phase, cell, d.target_region, key, path, float(d.value), t, d)


def _near(a: Optional[tuple[int, int]], b: Optional[tuple[int, int]], radius: float) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 <= radius * radius + 1e-9


def same_target(a: Recommendation, b: Recommendation, radius: float) -> bool:
    """Whether two recommendations point at the same target (see the module docstring)."""
    if a.family != b.family:
        return False
    if a.family == "region":
        return a.region_key == b.region_key
    return _near(a.target_cell, b.target_cell, 0.0 if a.family == "defuse" else radius)


def matches(rec: Recommendation, alt: Alternative, radius: float, n_levels: int) -> bool:
    """Whether an alternative of a decision is the recommendation's target."""
    if rec.family == "region":
        if alt.target_region is None or rec.region_key is None:
            return False
        level = int(alt.details.get("level", n_levels - 1)) % n_levels
        return (level, int(alt.target_region)) == rec.region_key
    return alt.target_cell is not None and _near(rec.target_cell, tuple(alt.target_cell), radius)


def reached(world: World, rec: Recommendation, pos: tuple[int, int]) -> bool:
    """The human stands on the target (phase 2: inside the target region); never for defusing."""
    if rec.family == "defuse":
        return False
    if rec.family == "region" and rec.region_key is not None:
        grid = world.grid
        i = int(grid.cell_index[pos[0], pos[1]])
        return i >= 0 and int(world.hierarchy.levels[rec.region_key[0]].region_of_cell[i]) == rec.region_key[1]
    return rec.target_cell is not None and tuple(rec.target_cell) == tuple(pos)


@dataclasses.dataclass
class StabilityEvent:
    """What the stabiliser did at one step."""

    shown: Recommendation
    held: bool  # the shown target differs from the decision's
    new: bool  # the shown target changed this step (adoption of any reason)
    switched: bool  # a counted switch
    reason: Optional[str]  # why the target changed (see REASONS), None when it did not
    value_new: float
    value_held: Optional[float]


class Stabiliser:
    """One human's hysteresis (see the module docstring).

    :param margin, margin_abs: the relative and absolute switch margins.
    :param match_radius: cells within which two cell targets are the same.
    :param enabled: ``False`` shows every decision as it came (target and path), still counting.
    """

    def __init__(self, world: World, *, margin: float = 0.1, margin_abs: float = 0.02, match_radius: float = 1.5,
                 enabled: bool = True):
        self.world = world
        self.margin, self.margin_abs, self.match_radius, self.enabled = margin, margin_abs, match_radius, enabled
        self.n_levels = len(world.hierarchy.levels)
        self.held: Optional[Recommendation] = None
        self._raw: Optional[Recommendation] = None
        self.switches = 0
        self.raw_switches = 0
        self.path_changes = 0
        self.raw_path_changes = 0
        self._shown_prev: Optional[tuple[Recommendation, np.ndarray]] = None
        self.holds = 0  # steps at which the shown target differed from the decision's
        self.steps = 0
        self.reasons: collections.Counter[str] = collections.Counter()

    def _is_switch(self, prev: Optional[Recommendation], new: Recommendation, pos: tuple[int, int]) -> bool:
        return (prev is not None and not same_target(prev, new, self.match_radius) and not reached(self.world, prev, pos)
                and "defuse" not in (prev.family, new.family))

    def _path_changed(self, prev: Optional[tuple[Recommendation, np.ndarray]], rec: Recommendation,
                      path: np.ndarray, pos: tuple[int, int]) -> bool:
        if prev is None or reached(self.world, prev[0], pos) or "defuse" in (prev[0].family, rec.family):
            return False
        on = np.flatnonzero((prev[1] == np.asarray(pos)).all(1))
        if not on.size:
            return False  # the human left the path: a new route is the human's doing
        rest = prev[1][on[-1]:]
        return not (len(rest) == len(path) and np.array_equal(rest, path))

    def held_value(self, d: Decision) -> Optional[float]:
        """The held target's value in decision ``d`` (matching alternative, else an upper bound)."""
        assert self.held is not None
        for alt in d.alternatives:
            if matches(self.held, alt, self.match_radius, self.n_levels):
                return float(alt.value)
        return float(min(a.value for a in d.alternatives)) if d.alternatives else None

    def needed_margin(self, v_held: float) -> float:
        return max(self.margin * abs(v_held), self.margin_abs)

    def update(self, t: int, pos: tuple[int, int], d: Decision) -> StabilityEvent:
        """Rate decision ``d`` of step ``t`` for the human at ``pos``; returns what is shown."""
        new = Recommendation.from_decision(d, t, self.n_levels)
        self.raw_switches += int(self._is_switch(self._raw, new, pos))
        self.raw_path_changes += int(self._path_changed(
            None if self._raw is None else (self._raw, self._raw.path), new, new.path, pos))
        self._raw = new
        self.steps += 1
        event = self._update(t, pos, d, new)
        shown = event.shown
        self.path_changes += int(self._path_changed(self._shown_prev, shown, shown.path, pos))
        self._shown_prev = (dataclasses.replace(shown), shown.path)
        return event

    def _update(self, t: int, pos: tuple[int, int], d: Decision, new: Recommendation) -> StabilityEvent:
        held, v_held = self.held, None
        reason: Optional[str] = None
        if held is None:
            reason = "first"
        elif same_target(held, new, self.match_radius):
            if not self.enabled:  # the raw decision, target and path as they came
                held.target_cell, held.target_region, held.region_key = new.target_cell, new.target_region, new.region_key
            path = advance_path(self.world.grid, held.path, pos) if self.enabled else new.path
            if path is None:
                reason = "stale"
            else:
                held.path, held.value, held.decision, held.phase = path, new.value, d, new.phase
                return StabilityEvent(held, False, False, False, None, new.value, new.value)
        elif reached(self.world, held, pos):
            reason = "reached"
        elif "defuse" in (held.family, new.family):
            reason = "defuse"
        elif not self.enabled:
            reason = "off"
        elif held.family != new.family:
            reason = "family"
        else:
            v_held = self.held_value(d)
            if v_held is None:
                reason = "unrated"
            elif new.value > v_held + self.needed_margin(v_held):
                reason = "better"
            else:
                path = advance_path(self.world.grid, held.path, pos)
                if path is None:
                    reason = "stale"
                else:
                    held.path, held.value = path, v_held
                    self.holds += 1
                    return StabilityEvent(held, True, False, False, None, new.value, v_held)
        switched = self._is_switch(held, new, pos)
        self.switches += int(switched)
        self.reasons[reason] += 1
        self.held = new
        return StabilityEvent(new, False, True, switched, reason, new.value, v_held)

    def per_minute(self, count: int, step_seconds: float) -> float:
        """``count`` events over this stabiliser's steps, per minute of ``step_seconds`` steps."""
        minutes = self.steps * step_seconds / 60.0
        return count / minutes if minutes > 0 else 0.0
