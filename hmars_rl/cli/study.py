"""``hmars study``: the leader-follower study of paper 4.3.2 with simulated dyads (docs/STUDY.md).

Runs conditions 1-3 for ``--dyads`` simulated participants with the confederate, then writes to
``--out``: ``study.json`` (every round, the summary and the tests), ``study.md`` (the table),
``study_leadership.png`` (Granger leadership over time per condition) and
``study_outcomes.png`` (the measures per condition); ``--json PATH`` writes the JSON there too.
The study settings come from the experiment config's ``study`` section when it has one, or
``--study YAML``, then the flags below. Every output is labelled as a simulation.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from hmars_rl.cli.common import (
    add_common,
    check_outputs,
    env_config_for_map,
    nonneg_int,
    positive_float,
    positive_int,
    write_json,
)
from hmars_rl.config import finite_json, from_dict, load_yaml
from hmars_rl.errors import ConfigError
from hmars_rl.study.plots import plot_leadership, plot_outcomes
from hmars_rl.study.runner import StudyConfig, describe_parameters, run_study
from hmars_rl.study.stats import study_markdown, summarise_study


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``study`` verb on the ``hmars`` subparsers."""
    p = subparsers.add_parser("study", help="leader-follower study (paper 4.3.2) with simulated dyads: "
                                            "conditions 1-3, Granger leadership, tests")
    p.add_argument("--dyads", type=positive_int, default=None, help="simulated participants (default: study.dyads, 30)")
    p.add_argument("--conditions", nargs="+", default=None, metavar="C",
                   help="conditions to play: 1 2 3 (default: all)")
    p.add_argument("--map", default=None, help="the study map (default: study.map, Boston_0_256)")
    p.add_argument("--steps", type=positive_int, default=None, help="steps per round, the time window (default 450 = 15 min)")
    p.add_argument("--seed", type=nonneg_int, default=None, help="base seed (default: study.seed)")
    p.add_argument("--workers", type=positive_int, default=None, help="worker processes (default: study.workers, 2)")
    p.add_argument("--planner", default=None, help="the planner guiding the team (default hmars)")
    p.add_argument("--balance", default=None, help="condition 3 switching: time or granger")
    p.add_argument("--window-s", type=positive_float, default=None, help="Granger window, seconds (a whole number of steps)")
    p.add_argument("--window-step-s", type=positive_float, default=None, help="Granger window shift, seconds")
    p.add_argument("--max-lag", type=positive_int, default=None, help="Granger largest lag, steps")
    p.add_argument("--null", default=None, help="Granger null: shift (circular-shift surrogates, default) or f (plain F-test)")
    p.add_argument("--surrogates", type=positive_int, default=None, help="Granger shift null: shifts per window")
    p.add_argument("--test", default=None, help="paired test: wilcoxon or t")
    p.add_argument("--study", default=None, metavar="YAML", help="a study config file (docs/STUDY.md)")
    p.add_argument("--report", default=None, metavar="JSON",
                   help="no new rounds: re-summarise the rounds of a study JSON and redraw its table and plots")
    p.add_argument("--out", default="out/study", help="output folder (default out/study)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_common(p)
    p.set_defaults(func=run)
    return p


def _conditions(values: list[str]) -> list[int]:
    out = []
    for v in values:
        try:
            out.append(int(v))
        except ValueError:
            raise ConfigError(f"--conditions: expected condition numbers (1, 2, 3), got {v!r}") from None
    return out


def study_config(args: argparse.Namespace, cfg):
    """The study config: ``--study`` or the experiment's ``study`` section, with the flags applied."""

    study = load_yaml(StudyConfig, args.study) if args.study else getattr(cfg, "study", None) or StudyConfig()
    changes = {k: getattr(args, k) for k in ("dyads", "map", "steps", "seed", "workers", "planner", "test")
               if getattr(args, k) is not None}
    if args.conditions is not None:
        changes["conditions"] = _conditions(args.conditions)
    if args.balance is not None:
        changes["switching"] = dataclasses.replace(study.switching, balance=args.balance)
    granger = {k: v for k, v in (("window_s", args.window_s), ("step_s", args.window_step_s),
                                 ("max_lag", args.max_lag), ("null", args.null), ("surrogates", args.surrogates))
               if v is not None}
    if granger:
        changes["granger"] = dataclasses.replace(study.granger, **granger)
    return dataclasses.replace(study, **changes)


def run(args: argparse.Namespace) -> int:
    """Run ``hmars study`` (module docstring); returns the exit code."""

    check_outputs(args, files=("json",), folders=("out",))
    if args.report:
        return _report(args)
    cfg = env_config_for_map(argparse.Namespace(config=args.config, maps_dir=args.maps_dir))
    study = study_config(args, cfg)
    gcfg = cfg.guidance
    study.validate(gcfg.step_seconds)
    cfg.env.validate()
    result = run_study(study, cfg.env, gcfg, maps_dir=args.maps_dir, progress=not args.quiet)
    result["parameters"] = describe_parameters(study, cfg.env, gcfg)
    write_outputs(result, Path(args.out), args.json)
    return 0


def _report(args: argparse.Namespace) -> int:
    """``--report JSON``: the summary, tests, table and plots again from a study JSON's rounds."""
    import json

    path = Path(args.report)
    if not path.is_file():
        raise ConfigError(f"--report: file not found: {path}")
    try:
        result = json.loads(path.read_text())
        study = from_dict(StudyConfig, result["config"])
        rounds = result["rounds"]
    except (ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"--report: {path} is not a study JSON written by hmars study ({exc})") from None
    result["conditions"] = {int(k): v for k, v in result["conditions"].items()}
    result["summary"] = summarise_study(rounds, study)
    write_outputs(result, Path(args.out), args.json)
    return 0


def write_outputs(result: dict, out: Path, json_path) -> None:
    """The plots, ``study.md`` (also printed) and ``study.json`` under ``out``; the JSON also at ``json_path``."""

    out.mkdir(parents=True, exist_ok=True)
    result["plots"] = {"leadership": str(plot_leadership(result, out / "study_leadership.png")),
                       "outcomes": str(plot_outcomes(result, out / "study_outcomes.png"))}
    text = study_markdown(result, result.get("parameters", ()))
    (out / "study.md").write_text(text + "\n")
    print(text)
    print(f"\n{len(result['rounds'])} rounds in {result['wall_s']:.0f} s; files in {out}")
    clean = finite_json(result)
    write_json(str(out / "study.json"), clean)
    write_json(json_path, clean)
