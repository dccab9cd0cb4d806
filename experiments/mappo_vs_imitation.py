"""Does MAPPO improve on the cloned team? MAPPO variants from one imitation checkpoint, paired.

Each variant resumes the same imitation checkpoint (``RUN/imitation.pt`` of ``hmars train``)
with its own ``train.ppo`` overrides and trains ``--iterations`` MAPPO iterations through
``hmars_rl.trainers.trainer.Trainer``, as ``hmars train --resume`` would. Then the imitation
checkpoint and every variant's final checkpoint play the same held-out episodes (map, mines and
seed shared), and each variant is compared with imitation pair by pair
(:func:`hmars_rl.evaluation.evaluate.compare_to_first`). A variant is written
``name:field=value,field=value`` over ``train.ppo`` fields (``train.seed=1``, a field named from
``train``, changes the trainer's seed: the rollouts' and minibatches' draws; a nested one is
named by its path, ``train.policy.option_timeout=8``), e.g.::

    .venv/bin/python experiments/mappo_vs_imitation.py RUN/imitation.pt --iterations 40 \\
        --variants default: kl_held:kl_decay_iterations=1000000 --json out/mappo_vs_imitation.json

The overrides apply over the imitation checkpoint's stored ``train.ppo``, not over today's
defaults; each variant prints where the two differ (``default:`` on a clone from before a change
of the defaults trains the old schedule).

``--reference [LABEL=]CKPT ...`` adds teams trained elsewhere (the shipped one, an earlier run's
variants) to the same episodes, and every team is then also compared with the first of them.
``--heldout-seed 200000`` plays validation maps instead of the held-out test maps, so that
schedules are chosen without looking at the maps the targets are measured on.

The training episodes' means (``charts/episode_defused`` on the training maps) are reported per
block of iterations beside the held-out figures, to show the trend within a run.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import yaml


def parse_variant(text: str) -> tuple[str, dict]:
    name, _, rest = text.partition(":")
    overrides = {}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            raise SystemExit(f"variant {text!r}: expected field=value, got {item!r}")
        overrides[key] = yaml.safe_load(value)
    return name, overrides


def with_fields(section: dict, fields: dict) -> dict:
    """``section`` with ``fields`` set, each named by its path below it (``seed``,
    ``policy.option_timeout``); the dicts along a path are copied, so ``section`` stays as it was."""
    out = dict(section)
    for key, value in fields.items():
        *parents, leaf = key.split(".")
        node = out
        for part in parents:
            if not isinstance(node.get(part), dict):
                raise SystemExit(f"variant field {key!r}: {part!r} is not a section of the config")
            node[part] = dict(node[part])
            node = node[part]
        node[leaf] = value
    return out


def parse_reference(text: str) -> tuple[str, str]:
    """``LABEL=CKPT`` or ``CKPT`` (labelled ``reference``) -> (label, path)."""
    label, sep, path = text.rpartition("=")
    if not sep:
        return "reference", text
    if not label or not path:
        raise argparse.ArgumentTypeError(f"--reference: expected LABEL=CKPT or CKPT, got {text!r}")
    return label, path


def ppo_differences(name: str, ppo: dict) -> str:
    """Where a variant's ``train.ppo`` differs from today's defaults: the overrides apply over the
    imitation checkpoint's stored config, which predates later changes of the defaults (e.g. a
    clone from before 2026-12-16 stores ``epochs: 3``), so ``default:`` means its schedule."""
    from hmars_rl.config import to_dict
    from hmars_rl.trainers.config import PPOConfig

    now = to_dict(PPOConfig())
    diff = {k: v for k, v in ppo.items() if k != "iterations" and now.get(k) != v}
    return f"{name}: train.ppo as today's defaults" if not diff else \
        f"{name}: train.ppo differs from today's defaults in " + ", ".join(f"{k}={v} (now {now.get(k)})" for k, v in diff.items())


def run_variant(imitation: str, work: Path, name: str, overrides: dict, iterations: int,
                eval_every: int = 0) -> tuple[dict[int, str], list]:
    """MAPPO from the imitation checkpoint with ``overrides``; its checkpoints to evaluate by
    MAPPO iteration (the final one, or one every ``eval_every`` iterations) and the
    per-iteration training-episode means of defused mines."""
    from hmars_rl.config import from_dict
    from hmars_rl.experiment import ExperimentConfig
    from hmars_rl.policies.checkpoint import load_checkpoint
    from hmars_rl.trainers.run import checkpoint_files, start_from_imitation
    from hmars_rl.trainers.trainer import RunOptions, Trainer

    cfg = dict(load_checkpoint(imitation)["config"])
    every = eval_every if eval_every > 0 else max(1, iterations)
    cfg["train"] = {**cfg["train"], "name": name, "runs_dir": str(work), "checkpoint_every": every,
                    "keep_checkpoints": -(-iterations // every) + 1}
    on_train = {k.removeprefix("train."): v for k, v in overrides.items() if k.startswith("train.")}
    on_ppo = {k: v for k, v in overrides.items() if not k.startswith("train.")}
    cfg["train"] = with_fields(cfg["train"], on_train)
    cfg["train"]["ppo"] = {**cfg["train"]["ppo"], **on_ppo, "iterations": iterations}
    print(ppo_differences(name, cfg["train"]["ppo"]) + "".join(f"; train.{k}={v}" for k, v in on_train.items()))
    cfg["train"]["eval"] = {**cfg["train"]["eval"], "maps": 0}
    exp = from_dict(ExperimentConfig, cfg)  # validated: a bad override names its field
    start_from_imitation(imitation, work / name, cfg)
    Trainer(exp, options=RunOptions(resume=True), say=lambda m: None).run()
    kept = {int(load_checkpoint(p)["counters"]["iteration"]): str(p) for p in checkpoint_files(work / name / "checkpoints")}
    return {it: p for it, p in kept.items() if it > 0}, _episode_means(work / name)


def _episode_means(run: Path) -> list[float]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    values: dict[int, float] = {}
    for f in sorted(run.glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(f))
        acc.Reload()
        if "charts/episode_defused" in acc.Tags()["scalars"]:
            values.update({e.step: e.value for e in acc.Scalars("charts/episode_defused")})
    return [values[k] for k in sorted(values)]


def plot_curves(path: str, runs: dict, report: dict, args) -> None:
    """Held-out defused mines (mean and 95% CI) against MAPPO iterations, one line per variant;
    the imitation checkpoint at iteration 0, the reference as a horizontal band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    row = lambda c: report["per_seed"][c]["learned"]["defused"]  # noqa: E731
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, r in runs.items():
        its = [0] + sorted(r["checkpoints"])
        rows = [row(args.imitation)] + [row(r["checkpoints"][i]) for i in its[1:]]
        mean = [v["mean"] for v in rows]
        ax.errorbar(its, mean, yerr=[[m - v["ci95"][0] for m, v in zip(mean, rows)],
                                     [v["ci95"][1] - m for m, v in zip(mean, rows)]], marker="o", capsize=3, label=name)
    for label, ckpt in args.reference[:1]:
        ref = row(ckpt)
        ax.axhspan(ref["ci95"][0], ref["ci95"][1], color="grey", alpha=0.2, label=f"{label} ({ckpt})")
    ax.set_xlabel("MAPPO iterations (2,048 env-steps each)")
    ax.set_ylabel(f"defused mines, {args.maps} maps (seeds {args.heldout_seed}+) x {args.repeats}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("imitation", help="an imitation checkpoint (RUN/imitation.pt of hmars train)")
    ap.add_argument("--variants", nargs="+", default=["default:"], help="name:field=value,... over train.ppo (train.FIELD=value: over train)")
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--maps", type=int, default=50, help="held-out maps of the paired evaluation")
    ap.add_argument("--heldout-seed", type=int, default=100000,
                    help="first map seed of the paired evaluation (100000: the held-out test maps; another range, "
                         "e.g. 200000, gives validation maps to compare schedules on without touching the test maps)")
    ap.add_argument("--repeats", type=int, default=1, help="episodes per held-out map (other mines and choices)")
    ap.add_argument("--blocks", type=int, default=4, help="blocks of iterations for the training trend")
    ap.add_argument("--eval-every", type=int, default=0,
                    help="also evaluate a checkpoint every N iterations (a held-out learning curve); 0: the last only")
    ap.add_argument("--reference", nargs="+", default=[], type=parse_reference, metavar="[LABEL=]CKPT",
                    help="further checkpoints to play the same episodes (e.g. the shipped one, or a variant of an "
                         "earlier run); every team is also compared with the first of them, pair by pair")
    ap.add_argument("--work", default=None, help="folder of the variants' runs (kept); default a temporary one")
    ap.add_argument("--plot", default=None, help="PNG of held-out defused mines against MAPPO iterations")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    import numpy as np

    from hmars_rl.evaluation.evaluate import compare_to_first, evaluate, format_comparison
    from hmars_rl.policies.checkpoint import env_of_checkpoint

    missing = [path for _, path in args.reference if not Path(path).is_file()]
    if missing or not Path(args.imitation).is_file():
        ap.error(f"no such checkpoint: {', '.join(missing or [args.imitation])}")
    variants = [parse_variant(v) for v in args.variants]
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="mappo_vs_bc_"))
    runs = {}
    for name, overrides in variants:
        t0 = time.perf_counter()
        kept, trend = run_variant(args.imitation, work, name, overrides, args.iterations, args.eval_every)
        blocks = [float(np.mean(b)) for b in np.array_split(np.asarray(trend), args.blocks) if len(b)]
        runs[name] = {"overrides": overrides, "checkpoint": kept[max(kept)], "train_s": time.perf_counter() - t0,
                      "checkpoints": kept,
                      "train_episode_defused_by_block": blocks}
        print(f"{name}: trained {runs[name]['train_s']:.0f} s; training episodes' defused by block "
              + ", ".join(f"{b:.2f}" for b in blocks), flush=True)
    names = {args.imitation: "imitation"}
    names.update({path: label for label, path in args.reference})
    for name, r in runs.items():
        names.update({c: name if c == r["checkpoint"] else f"{name}@{it}" for it, c in r["checkpoints"].items()})
    checkpoints = list(names)
    report = evaluate(env_of_checkpoint(args.imitation), checkpoints, n_maps=args.maps, planners=["learned"],
                      repeats=args.repeats, heldout_seed=args.heldout_seed)
    lines = ["| team | defused | confirmed | defused - imitation (paired) |", "|---|---|---|---|"]
    fmt = lambda v, sign="": f"{v['mean']:{sign}.2f} [{v['ci95'][0]:{sign}.2f}, {v['ci95'][1]:{sign}.2f}]"  # noqa: E731
    for c in checkpoints:
        row = report["per_seed"][c]["learned"]
        d = report["versus_first"].get(c, {}).get("defused")
        diff = fmt(d, "+") if d else ""
        lines.append(f"| {names[c]} | {fmt(row['defused'])} | {fmt(row['confirmed'])} | {diff} |")
    print("\n".join(lines))
    print(format_comparison(args.imitation, report["versus_first"]))
    versus_reference = {}
    if args.reference:
        first = args.reference[0][1]
        versus_reference = compare_to_first(report["episodes"], [first] + [c for c in checkpoints if c != first])
        print(format_comparison(first, versus_reference))
    if args.json:  # before the plot: a plotting error must not lose the evaluation
        out = {"imitation": args.imitation, "iterations": args.iterations, "maps": args.maps,
               "heldout_seed": args.heldout_seed, "repeats": args.repeats, "variants": runs,
               "per_team": {names[c]: report["per_seed"][c]["learned"] for c in checkpoints},
               "versus_imitation": {names[c]: v for c, v in report["versus_first"].items()},
               "reference": [{"label": label, "path": path} for label, path in args.reference],
               "versus_first_reference": {names[c]: v for c, v in versus_reference.items()},
               "eval_every": args.eval_every,
               "when": time.strftime("%Y-%m-%d %H:%M")}
        Path(args.json).write_text(json.dumps(out, indent=1))
    if args.plot:
        plot_curves(args.plot, runs, report, args)


if __name__ == "__main__":
    main()
