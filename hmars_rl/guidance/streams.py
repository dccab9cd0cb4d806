"""Guidance streams, one per human (H-MARS; MARS had one): modality, heatmap, message.

A :class:`TeamGuidance` holds a :class:`GuidanceStream` per human of an environment. Each
step, :meth:`TeamGuidance.step` turns the decisions of that step (from any planner or learned
policy: :class:`~hmars_rl.planning.base.Decision` objects, nothing else) and the shared belief
into one message per human (:mod:`hmars_rl.guidance.message`):

* the recommendation passes through the human's :class:`~hmars_rl.guidance.stability.Stabiliser`
  (hysteresis);
* **prescriptive** content is the path to the recommended target (phases 1 and 3: the target
  cell; phase 2: the nearest boundary cell of the target region, as the decision gives it) and
  an arrow along its start; **descriptive** content is the heatmap of the stream's type
  (:mod:`hmars_rl.guidance.heatmap`);
* modality ``prescriptive`` shows the path only, ``descriptive`` the heatmap only, ``both``
  both, and ``dynamic`` the path always and the heatmap at decision points: for
  ``dynamic_hold_steps`` steps after the shown target changed, and whenever the decision is
  contested (its best alternative within ``dynamic_contest`` of its value, relative).

Modality and type can be changed during an episode (:meth:`TeamGuidance.set_modality`,
:meth:`TeamGuidance.set_heatmap`, or scheduled by ``guidance.changes``). With
``guidance.steer`` the hook given to :func:`~hmars_rl.rollout.episode.run_episode` also
replaces each human's decision by the shown one, so a simulated human acts on what it is shown.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional

import numpy as np

from hmars_rl.envs.view import PlannerView
from hmars_rl.errors import ConfigError, HmarsError
from hmars_rl.guidance.config import GuidanceConfig, check_heatmap_type, check_modality
from hmars_rl.guidance.heatmap import Heatmap, build_heatmap, target_cells, visual_load
from hmars_rl.guidance.message import (
    PACKED_SCHEMA_VERSION,
    SCHEMA_VERSION,
    finite_or_none,
    heatmap_entry,
    path_entry,
    validate_message,
)
from hmars_rl.guidance.rationale import build_rationale
from hmars_rl.guidance.stability import Recommendation, Stabiliser, StabilityEvent
from hmars_rl.planning.base import Decision, path_action
from hmars_rl.world import World


class GuidanceError(HmarsError, ValueError):
    """Guidance cannot be built: an unknown human, or a decision whose path leaves the map."""


def check_decision(world: World, name: str, d: Optional[Decision]) -> None:
    """A decision guidance can be built from: present, with a (K, 2) path and target on the map."""
    if d is None:
        raise GuidanceError(f"{name}: no decision this step (guidance needs one decision per human)")
    h, w = world.grid.shape
    path = np.asarray(d.path)
    if path.ndim != 2 or path.shape[1] != 2 or len(path) == 0:
        raise GuidanceError(f"{name}: decision path must be a non-empty (K, 2) array of (row, col), got shape {path.shape}")
    off = (path[:, 0] < 0) | (path[:, 0] >= h) | (path[:, 1] < 0) | (path[:, 1] >= w)
    if off.any():
        k = int(np.argmax(off))
        raise GuidanceError(f"{name}: path cell {k} (row={path[k, 0]}, col={path[k, 1]}) is off the {h}x{w} map")
    if d.target_cell is not None:
        r, c = d.target_cell
        if not (0 <= r < h and 0 <= c < w):
            raise GuidanceError(f"{name}: target cell (row={r}, col={c}) is off the {h}x{w} map")


@dataclasses.dataclass
class StepRecord:
    """What one stream showed at one step (kept for summaries and rendering)."""

    t: int
    phase: Any
    modality: str
    heatmap: Heatmap
    show_path: bool
    show_heatmap: bool
    event: StabilityEvent
    load: dict[str, float]
    steer: bool = False  # the shown path differs from the decision's


class GuidanceStream:
    """One human's guidance stream.

    :param name: the human's agent name (``human_0``, ...).
    :param index: its agent index in the environment.
    """

    def __init__(self, name: str, index: int, modality: str, heatmap: int, world: World, config: GuidanceConfig):
        self.name, self.index, self.world, self.config = name, index, world, config
        self.modality = check_modality(modality, f"{name}.modality")
        self.heatmap = check_heatmap_type(heatmap, f"{name}.heatmap")
        self.stabiliser = Stabiliser(world, margin=config.switch_margin, margin_abs=config.switch_margin_abs,
                                     match_radius=config.match_radius_cells, enabled=config.hysteresis)
        self.last_new_t = -(10**9)
        self.last: Optional[StepRecord] = None
        self.history: list[StepRecord] = []

    def contested(self, d: Decision) -> bool:
        """The best alternative is within ``dynamic_contest`` (relative) of the decision's value."""
        if not d.alternatives:
            return False
        best = max(a.value for a in d.alternatives)
        return d.value - best <= self.config.dynamic_contest * abs(d.value)

    def shows(self, t: int, d: Decision) -> tuple[bool, bool]:
        """(prescriptive, descriptive) shown at step ``t``."""
        m = self.modality
        if m == "dynamic":
            recent = t - self.last_new_t < self.config.dynamic_hold_steps
            return True, recent or self.contested(d)
        return m in ("prescriptive", "both"), m in ("descriptive", "both")


class TeamGuidance:
    """The guidance streams of every human of one environment (see the module docstring).

    :param config: the guidance config (validated here).
    :param env_config: the simulator's config (the humans' confirm radius).
    :param world: the map and its hierarchy.
    :param agent_names, agent_groups: the environment's agents, as :class:`PlannerView` has them.
    :param packed: heatmaps packed (:func:`~hmars_rl.guidance.message.heatmap_entry`), for a
        client that decodes them; such messages say schema version 1.1.
    """

    def __init__(self, config: GuidanceConfig, env_config, world: World, agent_names: Iterable[str],
                 agent_groups: Iterable[str], packed: bool = False):
        config.validate()
        self.config, self.env_config, self.world = config, env_config, world
        self.packed = bool(packed)
        names, groups = list(agent_names), list(agent_groups)
        humans = [(i, n) for i, (n, g) in enumerate(zip(names, groups)) if g == "humans"]
        if not humans:
            raise GuidanceError("guidance: the environment has no humans to guide")
        self.streams: dict[str, GuidanceStream] = {
            n: GuidanceStream(n, i, config.modality, config.heatmap, world, config) for i, n in humans}
        for i, s in enumerate(config.streams):
            self._known(s.human, f"guidance.streams[{i}].human")
            if s.modality is not None:
                self.streams[s.human].modality = s.modality
            if s.heatmap is not None:
                self.streams[s.human].heatmap = int(s.heatmap)
        for i, c in enumerate(config.changes):
            self._known(c.human, f"guidance.changes[{i}].human")
        self._changes = sorted(config.changes, key=lambda c: c.step)
        self._next_change = 0
        self.steps = 0

    @classmethod
    def for_view(cls, config: GuidanceConfig, env_config, view: PlannerView) -> "TeamGuidance":
        return cls(config, env_config, view.world, view.agent_names, view.agent_groups)

    # ------------------------------------------------------------------ streams

    @property
    def humans(self) -> tuple[str, ...]:
        return tuple(self.streams)

    def _known(self, human: str, where: str) -> None:
        if human not in self.streams:
            raise ConfigError(f"{where}: {human!r} is not a human of this environment "
                              f"(humans: {', '.join(self.streams)})")

    def stream(self, human: str) -> GuidanceStream:
        """The stream of ``human``; GuidanceError naming the humans otherwise."""
        if human not in self.streams:
            raise GuidanceError(f"guidance: {human!r} is not a human of this environment "
                                f"(humans: {', '.join(self.streams)})")
        return self.streams[human]

    def set_modality(self, human: str, modality: str) -> None:
        """Change ``human``'s modality from the next step on."""
        self.stream(human).modality = check_modality(modality, f"{human}.modality")

    def set_heatmap(self, human: str, heatmap) -> None:
        """Change ``human``'s descriptive type (1-4 or its name) from the next step on."""
        self.stream(human).heatmap = check_heatmap_type(heatmap, f"{human}.heatmap")

    def _apply_changes(self, t: int) -> None:
        while self._next_change < len(self._changes) and self._changes[self._next_change].step <= t:
            c = self._changes[self._next_change]
            if c.modality is not None:
                self.set_modality(c.human, c.modality)
            if c.heatmap is not None:
                self.set_heatmap(c.human, c.heatmap)
            self._next_change += 1

    # ------------------------------------------------------------------ one step

    def target_of(self, rec: Recommendation) -> np.ndarray:
        """Free indices of the cells whose belief the recommendation goes for."""
        return target_cells(self.world, target_cell=rec.target_cell,
                            region=rec.region_key if rec.family == "region" else None,
                            confirm_radius=self.env_config.humans.confirm_radius)

    def step(self, view: PlannerView, decisions: Mapping[str, Decision]) -> dict[str, dict]:
        """One message per human for this step's decisions (JSON-ready dicts)."""
        cfg, world = self.config, self.world
        if getattr(view, "world", world) is not world:
            raise GuidanceError("guidance: the view shows another map than the streams were built for "
                                "(a core with a pool of maps drew a new one): build a TeamGuidance per episode")
        t = int(np.asarray(view.t).reshape(-1)[0])
        self._apply_changes(t)
        p_free = np.asarray(view.belief, dtype=np.float64)[world.grid.free]
        out: dict[str, dict] = {}
        for name, s in self.streams.items():
            d = decisions.get(name)
            check_decision(world, name, d)
            pos = (int(view.positions[s.index][0]), int(view.positions[s.index][1]))
            ev = s.stabiliser.update(t, pos, d)
            if ev.new:
                s.last_new_t = t
            rec = ev.shown
            show_path, show_heatmap = s.shows(t, d)
            hm = build_heatmap(world, p_free, s.heatmap, phase=rec.phase, position=pos, target_cell=rec.target_cell,
                               horizon_cells=cfg.horizon_cells, level=cfg.level)
            load = visual_load(world, hm, p_free, self.target_of(rec))
            basis = cfg.justification if cfg.justification != "auto" else ("environment" if show_heatmap else "policy")
            needed = s.stabiliser.needed_margin(ev.value_held) if ev.held and ev.value_held is not None else None
            rationale = build_rationale(world, p_free, rec, d, ev, position=pos,
                                        confirm_radius=self.env_config.humans.confirm_radius, basis=basis,
                                        n_alternatives=cfg.n_alternatives, match_radius=cfg.match_radius_cells,
                                        margin_needed=needed)
            # The shown path is not the decision's (a held target, or the held route to the same
            # target): its first move is the recommended action, and what steering makes the human do.
            steer = ev.held or (rec.family != "defuse" and not np.array_equal(rec.path, np.asarray(d.path)))
            action = path_action(rec.path) if steer else int(d.action)
            out[name] = {
                "schema_version": PACKED_SCHEMA_VERSION if self.packed and show_heatmap else SCHEMA_VERSION,
                "t": t,
                "time_s": t * cfg.step_seconds,
                "human": name,
                "phase": rec.phase,
                "modality": s.modality,
                "shown": {"prescriptive": show_path, "descriptive": show_heatmap},
                "path": path_entry(world, rec.path, target_cell=rec.target_cell, target_region=rec.target_region,
                                   action=action, arrow_cells=cfg.arrow_cells) if show_path else None,
                "heatmap": heatmap_entry(world, hm, max_items=cfg.max_heatmap_items, digits=cfg.value_digits,
                                         packed=self.packed) if show_heatmap else None,
                "rationale": rationale,
                "stability": {"held": ev.held, "new": ev.new, "switched": ev.switched, "reason": ev.reason,
                              "since": rec.since, "value_new": ev.value_new,
                              "value_held": finite_or_none(ev.value_held),
                              "switches": s.stabiliser.switches, "raw_switches": s.stabiliser.raw_switches},
            }
            s.last = StepRecord(t, rec.phase, s.modality, hm, show_path, show_heatmap, ev, load, steer)
            s.history.append(s.last)
        self.steps += 1
        return out

    def steered(self, decisions: Mapping[str, Decision]) -> dict[str, Decision]:
        """``decisions`` with each human's replaced by the one shown at the last step, where they differ."""
        out = dict(decisions)
        for name, s in self.streams.items():
            if s.last is None or not s.last.steer:
                continue
            rec = s.last.event.shown
            out[name] = dataclasses.replace(
                decisions[name], action=path_action(rec.path), phase=rec.phase, target_cell=rec.target_cell,
                target_region=rec.target_region, path=rec.path, value=rec.value,
                values={**rec.decision.values, "guidance_held": 1.0})
        return out

    def hook(self, sink: Optional[Callable[[PlannerView, dict[str, dict]], None]] = None
             ) -> Callable[[PlannerView, dict[str, Decision]], None]:
        """An ``on_step`` for :func:`~hmars_rl.rollout.episode.run_episode`.

        Builds the messages, passes them to ``sink(view, messages)``, and with
        ``guidance.steer`` writes the shown decisions into the dict the loop reads its actions
        from (``run_episode`` takes each agent's action from that dict after ``on_step``).
        """

        def on_step(view: PlannerView, decisions: dict[str, Decision]) -> None:
            messages = self.step(view, decisions)
            if sink is not None:
                sink(view, messages)
            if self.config.steer:
                decisions.update(self.steered(decisions))

        return on_step

    # ------------------------------------------------------------------ summary

    def summary(self) -> dict:
        """Per human: switches (shown and raw) and per minute, holds, reasons, mean visual load."""
        cfg = self.config
        out: dict[str, Any] = {"steps": self.steps, "step_seconds": cfg.step_seconds, "hysteresis": cfg.hysteresis,
                               "switch_margin": cfg.switch_margin, "switch_margin_abs": cfg.switch_margin_abs,
                               "humans": {}}
        for name, s in self.streams.items():
            st = s.stabiliser
            loads = [r.load for r in s.history if r.show_heatmap]
            mean = {}
            for k in ("items", "entropy_bits", "coverage", "salience"):
                xs = np.array([x[k] for x in loads], dtype=np.float64)
                xs = xs[np.isfinite(xs)]
                mean[k] = float(xs.mean()) if xs.size else None
            out["humans"][name] = {
                "modality": s.modality, "heatmap": s.heatmap,
                "switches": st.switches, "raw_switches": st.raw_switches,
                "switches_per_min": st.per_minute(st.switches, cfg.step_seconds),
                "raw_switches_per_min": st.per_minute(st.raw_switches, cfg.step_seconds),
                "path_changes": st.path_changes, "raw_path_changes": st.raw_path_changes,
                "path_changes_per_min": st.per_minute(st.path_changes, cfg.step_seconds),
                "raw_path_changes_per_min": st.per_minute(st.raw_path_changes, cfg.step_seconds),
                "held_steps": st.holds, "adoptions": dict(st.reasons),
                "heatmap_steps": len(loads), "mean_load_shown": mean,
            }
        return out


class MessageWriter:
    """Appends messages to a JSON-lines file, one message per line (``open`` / ``close``)."""

    def __init__(self, path: str | Path, validate: bool = False):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("w")
        self.validate = validate
        self.count = 0

    def __call__(self, view: PlannerView, messages: dict[str, dict]) -> None:
        for m in messages.values():
            if self.validate:
                validate_message(m)
            self._f.write(json.dumps(m, separators=(",", ":")) + "\n")
            self.count += 1

    def close(self) -> None:
        self._f.close()
