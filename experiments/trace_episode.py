"""Trace one evaluation episode of ``hmars eval``: the humans' cells, goal regions and actions,
the confirmed open mines and the defusal progress, every ``--every`` steps, and at the end the
episode's summary, with ``stalled_defuse_steps``: the human-steps of the defuse action while no
mine advanced (a dyadic defusal needs both humans at the mine: a lone defuser only waits), and
``split_wait_steps`` (``split_wait_longest``: the longest run of them): steps in which the two
humans were each in defuse range of an open mine and of no common one, so neither could advance.
What found the split-defusal deadlock of 2026-12-17 (CHANGELOG.md)::

    python experiments/trace_episode.py checkpoints/default.pt --map-offset 0 --seed 50

The episode is the one ``hmars eval`` plays for held-out map ``procedural+OFFSET`` and episode
seed ``SEED`` (``--heldout-seed`` as ``train.eval.heldout_seed``; the default config's test maps).
"""

from __future__ import annotations

import argparse
import dataclasses
import json


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint", help="a team checkpoint, or 'hmars' for the tabular teacher")
    ap.add_argument("--map-offset", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0, help="episode seed")
    ap.add_argument("--heldout-seed", type=int, default=100000)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--every", type=int, default=10, help="print every N-th step (0: the summary only)")
    ap.add_argument("--config", default=None)
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from hmars_rl.rollout.episode import run_episode
    from hmars_rl.evaluation.evaluate import episode_setup
    from hmars_rl.experiment import load_config

    exp = load_config(args.config)
    env = dataclasses.replace(exp.env, map=dataclasses.replace(exp.env.map, seed=args.heldout_seed))
    learned = args.checkpoint != "hmars"
    ep = episode_setup(env, None, args.map_offset, "learned" if learned else "hmars", args.seed,
                       args.steps, args.checkpoint if learned else None, 1.0)
    core, planner = ep.core, ep.planner
    humans = [a for a, g in enumerate(core.agent_group) if g == "humans"]
    rows = []

    def open_mines():
        return (core.mine_confirmed[0] & ~core.mine_defused[0]).tolist()

    split = {"steps": 0, "run": 0, "longest": 0}

    def count_split_wait():
        """Both humans in defuse range of open mines, and of no common one: neither can advance."""
        near = core._defusable()[0, humans]  # (humans, mines)
        now = len(humans) == 2 and bool(near[0].any()) and bool(near[1].any()) and not bool((near[0] & near[1]).any())
        split["steps"] += now
        split["run"] = split["run"] + 1 if now else 0
        split["longest"] = max(split["longest"], split["run"])

    def on_step(view, decisions):
        count_split_wait()
        rows.append({"t": int(view.t[0]), "humans": core.pos[0, humans].tolist(),
                     "goals": [decisions[view.agent_names[a]].target_region for a in humans],
                     "actions": [decisions[view.agent_names[a]].action for a in humans],
                     "open_mines": [divmod(int(c), core.W) for c, ok in zip(core.mine_cell[0].tolist(), open_mines()) if ok],
                     "progress": int(core.mine_progress[0].sum()), "defused": int(core.mine_defused[0].sum())})

    log = run_episode(core, planner, seed=args.seed, max_steps=args.steps, on_step=on_step)
    for row in rows[:: args.every] if args.every else []:
        print(json.dumps(row))
    print(json.dumps({**log.summary(), "split_wait_steps": split["steps"], "split_wait_longest": split["longest"],
                      "checkpoint": args.checkpoint, "map": f"procedural+{args.map_offset}",
                      "seed": args.seed}))


if __name__ == "__main__":
    main()
