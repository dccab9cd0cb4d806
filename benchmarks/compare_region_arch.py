"""cnn vs graph region policy on one budget (issue 28): `python benchmarks/compare_region_arch.py
--json results/region_arch_compare.json`.

Trains ``--config`` (default ``benchmarks/configs/arch_compare.yaml``) once per
``policy.region_arch``, same seed, same maps, same teacher data size, then plays both teams and
tabular H-MARS on the same episodes: ``--eval-maps`` held-out procedural maps (``train.eval``'s
seeds), and zero-shot ``--street-episodes`` seeds of each ``--street-maps`` map in a
``--street-steps`` window. Reports per team the paired ratio of mines defused to H-MARS's with its
95% bootstrap CI (:func:`hmars_rl.stats.paired_ratio`), the mean defused with
:func:`hmars_rl.stats.mean_ci`, the training wall time and the decision latency.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from hmars_rl.evaluation.evaluate import evaluate
from hmars_rl.experiment import load_config
from hmars_rl.trainers.trainer import RunOptions, Trainer

ROOT = Path(__file__).resolve().parent.parent


def per_team(report: dict, checkpoints: dict[str, str]) -> dict:
    """The learned rows of each team and H-MARS's, from an evaluation of several checkpoints."""
    out = {}
    per_seed = report.get("per_seed") or {checkpoints[next(iter(checkpoints))]: report["summary"]}
    for arch, ckpt in checkpoints.items():
        row = per_seed[ckpt]
        out[arch] = {k: row["learned"][k] for k in ("defused", "confirmed", "defused_vs_hmars", "latency_ms_median",
                                                     "latency_ms_p95")}
        out["hmars"] = {k: row["hmars"][k] for k in ("defused", "confirmed", "latency_ms_median")}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "benchmarks" / "configs" / "arch_compare.yaml"))
    ap.add_argument("--archs", nargs="+", default=["cnn", "graph"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-maps", type=int, default=20)
    ap.add_argument("--street-maps", nargs="*", default=["Boston_0_256", "NewYork_0_256"])
    ap.add_argument("--street-episodes", type=int, default=3)
    ap.add_argument("--street-steps", type=int, default=450)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--trained", nargs="*", default=[], help="archs whose run folders' newest checkpoints are used, "
                                                             "not trained again")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    checkpoints, training = {}, {}
    for arch in args.archs:
        exp = load_config(args.config)
        exp.train.policy.region_arch = arch
        exp.train.seed = args.seed
        exp.train.name = f"{exp.train.name}_{arch}_s{args.seed}"
        run_dir = Path(exp.train.runs_dir) / exp.train.name
        t0 = time.perf_counter()
        if arch in args.trained:
            ckpt = str(max((run_dir / "checkpoints").glob("ckpt_*.pt"), key=lambda p: int(p.stem.split("_")[1])))
        else:
            result = Trainer(exp, options=RunOptions(progress=False, overwrite=True), say=print).run()
            ckpt = result["checkpoint"]
        training[arch] = {"wall_s": round(time.perf_counter() - t0, 1), "checkpoint": ckpt}
        checkpoints[arch] = ckpt
        print(f"{arch}: trained in {training[arch]['wall_s']} s -> {ckpt}", flush=True)
    exp = load_config(args.config)
    env = exp.env
    out = {"benchmark": "region policy cnn vs graph, same budget", "config": args.config, "seed": args.seed,
           "training": training}
    t0 = time.perf_counter()
    held = evaluate(env, list(checkpoints.values()), n_maps=args.eval_maps, heldout_seed=exp.train.eval.heldout_seed,
                    steps=exp.train.eval.steps, planners=["learned", "hmars"], workers=args.workers, progress=False)
    out["heldout_procedural"] = {"maps": args.eval_maps, "steps": exp.train.eval.steps,
                                 "wall_s": round(time.perf_counter() - t0, 1), **per_team(held, checkpoints)}
    print(json.dumps(out["heldout_procedural"], indent=1), flush=True)
    for m in args.street_maps:
        t0 = time.perf_counter()
        rep = evaluate(env, list(checkpoints.values()), maps=[m], n_maps=args.street_episodes,
                       steps=args.street_steps, planners=["learned", "hmars"], workers=args.workers, progress=False)
        out[f"zero_shot_{m}"] = {"episodes": args.street_episodes, "steps": args.street_steps,
                                 "wall_s": round(time.perf_counter() - t0, 1), **per_team(rep, checkpoints)}
        print(m, json.dumps(out[f"zero_shot_{m}"], indent=1), flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
