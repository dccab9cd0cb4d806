"""The bad-input sweep (issue 32): `python benchmarks/bad_inputs.py --json results/bad_inputs.json`.

Runs ~150 bad inputs across the verbs of ``hmars``, each through the CLI in its own
subprocess with a timeout, and sorts the outcomes:

* ``clear``: exit 2 with a one-line ``hmars: error: ...`` (or argparse's usage error) and no
  traceback: what a user's mistake should get;
* ``traceback``: a Python traceback on stderr;
* ``silent``: exit 0 for an input that means nothing (a nonsense result, no error);
* ``crash``: any other exit code (e.g. killed for memory) or no exit within the timeout.

The target is zero of everything but ``clear``.

By default each case runs in a process forked from this one after it imported ``hmars_rl``
once (importing torch costs seconds per case otherwise): the child calls the CLI's ``main``
with the case's arguments, its stdout and stderr go to files, an uncaught exception prints its
traceback and exits 1 like the interpreter; ``--spawn`` runs ``python -m hmars_rl.cli`` afresh
for every case instead. A case marked ``warn`` is a contradiction
that may run on (exit 0) if stderr carries a ``warning:`` naming it. Every case runs in a
scratch folder; the fixture files (bad YAMLs, maps, a file where a folder is meant) are made
there. ``HMARS_MAX_MEMORY_GB`` is set to 2 so that the size cases are refused up front.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CKPT = str(ROOT / "checkpoints" / "default.pt")
BAD_DIR = "/proc/hmars_no_such_dir"  # not creatable, even by root


def fixtures(tmp: Path) -> dict[str, str]:
    """The files the cases name, made under ``tmp``; their paths by key."""
    f = {}

    def put(name: str, text: str | bytes) -> str:
        p = tmp / name
        p.write_bytes(text) if isinstance(text, bytes) else p.write_text(text)
        f[name.split(".")[0]] = str(p)
        return str(p)

    put("afile.txt", "a file where a folder is meant\n")
    (tmp / "adir").mkdir(exist_ok=True)
    f["adir"] = str(tmp / "adir")
    put("binary.yaml", bytes(range(256)) * 4)
    put("malformed.yaml", "env:\n  max_steps: [1, 2\n  seed: {\n")
    put("toplist.yaml", "- env\n- train\n")
    put("topscalar.yaml", "42\n")
    put("dupkey.yaml", "env:\n  max_steps: 100\n  max_steps: 200\n")
    put("lr_inf.yaml", "train:\n  ppo:\n    lr: .inf\n")
    put("lr_nan.yaml", "train:\n  ppo:\n    lr: .nan\n")
    put("street_unseen.yaml", "train:\n  street_maps: [Boston_0_256, NewYork_0_256]\n")
    put("street_shape.yaml", "train:\n  street_maps: [Boston_0_256]\n")
    put("graph_augment.yaml", "train:\n  policy:\n    region_arch: graph\n  teacher:\n    augment_regions: true\n")
    put("defuse_nan.yaml", "env:\n  reward:\n    defuse: .nan\n")
    put("penalty_huge.yaml", "env:\n  reward:\n    time_penalty: -1.0e+308\n")
    put("confirm_inf.yaml", "env:\n  reward:\n    confirm: -.inf\n")
    put("cell_inf.yaml", "env:\n  map:\n    cell_size_m: .inf\n")
    put("sigma_inf.yaml", "env:\n  targets:\n    hotspot_sigma: .inf\n")
    put("radius_inf.yaml", "env:\n  humans:\n    sensor_radius: .inf\n")
    put("pfa_above_pd.yaml", "env:\n  humans:\n    pd: 0.3\n    pfa: 0.6\n")
    put("huge_map.yaml", "env:\n  map:\n    height: 100000\n    width: 100000\n")
    put("zero_map.yaml", "env:\n  map:\n    height: 0\n    width: 0\n")
    put("batch0.yaml", "demo:\n  batch_size: 0\n")
    put("negseed.yaml", "env:\n  seed: -1\n")
    put("maxsteps0.yaml", "env:\n  max_steps: 0\n")
    put("targets0.yaml", "env:\n  targets:\n    n_targets: 0\n")
    put("empty_list.yaml", "[]\n")
    put("study_list.yaml", "- dyads\n")
    put("study_dyads0.yaml", "dyads: 0\n")
    put("guide_binary.yaml", bytes(range(200, 256)) * 10)
    put("bad.map", "type octile\nheight 3\nwidth 4\nmap\n....\n....\n")
    put("binary.map", bytes(range(256)) * 8)
    put("notckpt.pt", "not a checkpoint\n")
    put("report_list.json", "[1, 2, 3]\n")
    put("rep_nomap.yaml", "task_maps: [No_such_map_9]\n")
    put("rep_seeds0.yaml", "seeds: 0\n")
    put("rep_unknown.yaml", "seedz: 3\n")
    put("rep_eps.jsonl", '{"map": "random32", "planner": "oracle", "seed": 0, "steps_asked": 7, "compliance": 0.9}\n')
    (tmp / "rep_done").mkdir(exist_ok=True)
    (tmp / "rep_done" / "report.md").write_text("# a finished report\n")
    f["rep_done"] = str(tmp / "rep_done")
    put("report_binary.json", bytes(range(256)))
    big = tmp / "big5000.map"
    if not big.is_file():
        row = "." * 5000 + "\n"
        big.write_text("type octile\nheight 5000\nwidth 5000\nmap\n" + row * 5000)
    f["big5000"] = str(big)
    return f


def cases(f: dict[str, str]) -> list[tuple[str, list[str], str]]:
    """(name, argv after ``hmars``, expectation) of every case; expectation ``error`` or ``warn``."""
    A, D, B = f["afile"], f["adir"], BAD_DIR
    under = f"{A}/x"  # a path below a regular file
    cfgs = ["binary", "malformed", "toplist", "topscalar", "dupkey", "lr_inf", "lr_nan", "defuse_nan",
            "penalty_huge", "confirm_inf", "cell_inf", "sigma_inf", "radius_inf", "huge_map", "zero_map",
            "maxsteps0", "targets0", "empty_list"]
    c: list[tuple[str, list[str], str]] = []
    E = "error"
    # world
    c += [(f"world config {k}", ["world", "--config", f[k]], E) for k in cfgs]
    c += [("world config missing", ["world", "--config", "nope.yaml"], E),
          ("world config is a folder", ["world", "--config", D], E),
          ("world pfa above pd", ["world", "--config", f["pfa_above_pd"]], E),
          ("world --levels 0", ["world", "--levels", "0"], E),
          ("world --levels -1", ["world", "--levels", "-1"], E),
          ("world --levels abc", ["world", "--levels", "abc"], E),
          ("world --regions 0", ["world", "--regions", "0"], E),
          ("world --regions -3", ["world", "--regions", "-3"], E),
          ("world --json unwritable", ["world", "--json", f"{B}/w.json"], E),
          ("world --json a folder", ["world", "--json", D], E),
          ("world --json under a file", ["world", "--json", f"{under}.json"], E),
          ("world --render unwritable", ["world", "--render", f"{B}/w.png"], E),
          ("world --render a folder", ["world", "--render", D], E),
          ("world --render under a file", ["world", "--render", f"{under}.png"], E),
          ("world --maps-dir missing", ["world", "den312d", "--maps-dir", "no_such_dir"], E),
          ("world --maps-dir a file", ["world", "den312d", "--maps-dir", A], E),
          ("world map missing", ["world", "No_such_map_9"], E),
          ("world map truncated", ["world", f["bad"]], E),
          ("world map binary", ["world", f["binary"]], E),
          ("world map 5000x5000", ["world", f["big5000"]], E)]
    # demo
    c += [(f"demo config {k}", ["demo", "--config", f[k], "--quiet", "--out", "o"], E)
          for k in ("binary", "lr_inf", "defuse_nan", "penalty_huge", "huge_map", "batch0")]
    c += [("demo --steps 0", ["demo", "--steps", "0", "--quiet", "--out", "o"], E),
          ("demo --steps -5", ["demo", "--steps", "-5", "--quiet", "--out", "o"], E),
          ("demo --out a file", ["demo", "--out", A, "--quiet"], E),
          ("demo --out unwritable", ["demo", "--out", f"{B}/o", "--quiet"], E),
          ("demo --out under a file", ["demo", "--out", under, "--quiet"], E),
          ("demo --json a folder", ["demo", "--json", D, "--quiet", "--out", "o"], E),
          ("demo --json unwritable", ["demo", "--json", f"{B}/d.json", "--quiet", "--out", "o"], E),
          ("demo --maps-dir missing", ["demo", "--maps-dir", "no_such_dir", "--quiet", "--out", "o"], E),
          ("demo --map 5000x5000", ["demo", "--map", f["big5000"], "--quiet", "--out", "o"], E)]
    # run
    c += [(f"run config {k}", ["run", "--config", f[k]], E)
          for k in ("binary", "toplist", "dupkey", "lr_inf", "defuse_nan", "penalty_huge", "confirm_inf",
                    "huge_map", "radius_inf", "negseed")]
    c += [("run --steps 0", ["run", "--steps", "0"], E),
          ("run --steps -5", ["run", "--steps", "-5"], E),
          ("run --frame-every 0", ["run", "--frame-every", "0"], E),
          ("run --frame-every -2", ["run", "--frame-every", "-2"], E),
          ("run --compliance 1.5", ["run", "--compliance", "1.5"], E),
          ("run --compliance -0.1", ["run", "--compliance", "-0.1"], E),
          ("run --compliance nan", ["run", "--compliance", "nan"], E),
          ("run --seed -1", ["run", "--seed", "-1", "--steps", "5"], E),
          ("run --planner nosuch", ["run", "--planner", "nosuch"], E),
          ("run --map missing", ["run", "--map", "No_such_map_9"], E),
          ("run --maps-dir missing", ["run", "--maps-dir", "no_such_dir"], E),
          ("run --render unwritable", ["run", "--render", f"{B}/r.gif", "--steps", "5"], E),
          ("run --render a folder", ["run", "--render", D, "--steps", "5"], E),
          ("run --json unwritable", ["run", "--json", f"{B}/r.json", "--steps", "5"], E),
          ("run --json under a file", ["run", "--json", f"{under}.json", "--steps", "5"], E),
          ("run --map 5000x5000", ["run", "--map", f["big5000"]], E)]
    # bench
    c += [("bench env --repeats 0", ["bench", "env", "--repeats", "0", "--quiet"], E),
          ("bench env --repeats -1", ["bench", "env", "--repeats", "-1", "--quiet"], E),
          ("bench env --threads 0", ["bench", "env", "--threads", "0", "--quiet"], E),
          ("bench env --threads -2", ["bench", "env", "--threads", "-2", "--quiet"], E),
          ("bench env --batch-sizes 0", ["bench", "env", "--batch-sizes", "0", "--quiet"], E),
          ("bench env --batch-sizes -4", ["bench", "env", "--batch-sizes", "-4", "--quiet"], E),
          ("bench env --steps 0", ["bench", "env", "--steps", "0", "--quiet"], E),
          ("bench env --maps nosuch", ["bench", "env", "--maps", "No_such_map_9", "--quiet"], E),
          ("bench env --maps-dir missing", ["bench", "env", "--maps-dir", "no_such_dir", "--quiet"], E),
          ("bench env --json unwritable", ["bench", "env", "--json", f"{B}/b.json", "--quiet"], E),
          ("bench env --json a folder", ["bench", "env", "--json", D, "--quiet"], E),
          ("bench env --batch-sizes huge", ["bench", "env", "--batch-sizes", "100000000", "--quiet",
                                            "--maps", "procedural64"], E),
          ("bench planners --replans 0", ["bench", "planners", "--replans", "0", "--quiet"], E),
          ("bench planners --cap-s 0", ["bench", "planners", "--cap-s", "0", "--quiet"], E),
          ("bench planners --cap-s nan", ["bench", "planners", "--cap-s", "nan", "--quiet"], E),
          ("bench planners --plot unwritable", ["bench", "planners", "--plot", f"{B}/p.png", "--quiet"], E),
          ("bench planners --plot a folder", ["bench", "planners", "--plot", D, "--quiet"], E),
          ("bench planners --planners nosuch", ["bench", "planners", "--planners", "nosuch", "--quiet"], E),
          ("bench planners --maps nosuch", ["bench", "planners", "--maps", "No_such_map_9", "--quiet"], E),
          ("bench task --seeds 0", ["bench", "task", "--seeds", "0", "--quiet"], E),
          ("bench task --seeds -1", ["bench", "task", "--seeds", "-1", "--quiet"], E),
          ("bench task --workers 0", ["bench", "task", "--workers", "0", "--quiet"], E),
          ("bench task --steps 0", ["bench", "task", "--steps", "0", "--quiet"], E),
          ("bench task --planner-budget-s -1", ["bench", "task", "--planner-budget-s", "-1", "--quiet"], E),
          ("bench task --planners nosuch", ["bench", "task", "--planners", "oracle", "nosuch", "--quiet"], E)]
    # train
    c += [(f"train config {k}", ["train", "--config", f[k], "--quiet", "--name", "t"], E)
          for k in ("binary", "malformed", "toplist", "dupkey", "lr_inf", "lr_nan", "defuse_nan", "penalty_huge")]
    c += [("train --seeds -1", ["train", "--seeds", "-1", "--quiet", "--name", "t"], E),
          ("train --seeds a,b", ["train", "--seeds", "a,b", "--quiet", "--name", "t"], E),
          ("train --seeds 1,1", ["train", "--seeds", "1,1", "--quiet", "--name", "t"], E),
          ("train --iterations -1", ["train", "--iterations", "-1", "--quiet", "--name", "t"], E),
          ("train --eval-maps -1", ["train", "--eval-maps", "-1", "--quiet", "--name", "t"], E),
          ("train --collectors 0", ["train", "--collectors", "0", "--quiet", "--name", "t"], E),
          ("train --json unwritable", ["train", "--json", f"{B}/t.json", "--quiet", "--name", "t"], E),
          ("train --json a folder", ["train", "--json", D, "--quiet", "--name", "t"], E),
          ("train --maps-dir missing", ["train", "--maps-dir", "no_such_dir", "--quiet", "--name", "t"], E),
          ("train --device cuda without one", ["train", "--device", "cuda", "--quiet", "--name", "t"], E),
          ("train --device nosuch", ["train", "--device", "tpu", "--quiet", "--name", "t"], E),
          ("train graph with augmented regions", ["train", "--config", f["graph_augment"], "--quiet", "--name", "t"], E),
          ("train on a street map kept for zero-shot tests", ["train", "--config", f["street_unseen"], "--quiet", "--name", "t"], E),
          ("train on a street map of another shape than env.map", ["train", "--config", f["street_shape"], "--quiet",
                                                                   "--name", "t"], E)]
    # eval
    ev = ["eval", CKPT, "--quiet"]
    c += [("eval --episodes 0", [*ev, "--episodes", "0"], E),
          ("eval --episodes -1", [*ev, "--episodes", "-1"], E),
          ("eval --repeats 0", [*ev, "--repeats", "0", "--episodes", "1"], E),
          ("eval --steps 0", [*ev, "--steps", "0", "--episodes", "1"], E),
          ("eval --steps -5", [*ev, "--steps", "-5", "--episodes", "1"], E),
          ("eval --workers 0", [*ev, "--workers", "0", "--episodes", "1"], E),
          ("eval --workers -1", [*ev, "--workers", "-1", "--episodes", "1"], E),
          ("eval --temperature nan", [*ev, "--temperature", "nan", "--episodes", "1"], E),
          ("eval --temperature -1", [*ev, "--temperature", "-1", "--episodes", "1"], E),
          ("eval --region-temperature inf", [*ev, "--region-temperature", "inf", "--episodes", "1"], E),
          ("eval --json unwritable", [*ev, "--json", f"{B}/e.json", "--episodes", "1"], E),
          ("eval --json a folder", [*ev, "--json", D, "--episodes", "1"], E),
          ("eval --json under a file", [*ev, "--json", f"{under}.json", "--episodes", "1"], E),
          ("eval --maps-dir missing", [*ev, "--maps-dir", "no_such_dir", "--episodes", "1"], E),
          ("eval --map missing", [*ev, "--map", "No_such_map_9", "--episodes", "1"], E),
          ("eval --planners nosuch", [*ev, "--planners", "nosuch", "--episodes", "1"], E),
          ("eval --config binary", [*ev, "--config", f["binary"], "--episodes", "1"], E),
          ("eval checkpoint missing", ["eval", "nope.pt", "--quiet"], E),
          ("eval checkpoint not one", ["eval", f["notckpt"], "--quiet"], E),
          ("eval checkpoint a folder", ["eval", D, "--quiet"], E)]
    # export
    c += [("export --out a file", ["export", CKPT, "--out", A], E),
          ("export --out unwritable", ["export", CKPT, "--out", f"{B}/x"], E),
          ("export --out under a file", ["export", CKPT, "--out", under], E),
          ("export checkpoint missing", ["export", "nope.pt", "--out", "x"], E),
          ("export checkpoint not one", ["export", f["notckpt"], "--out", "x"], E),
          ("export --map missing", ["export", CKPT, "--out", "x", "--map", "No_such_map_9"], E),
          ("export --maps-dir missing", ["export", CKPT, "--out", "x", "--maps-dir", "no_such_dir"], E),
          ("export --json unwritable", ["export", CKPT, "--out", "x", "--json", f"{B}/x.json"], E),
          ("export --json a folder", ["export", CKPT, "--out", "x", "--json", D], E)]
    # guide
    gd = ["guide", "--quiet", "--out", "g", "--no-frames"]
    c += [("guide --steps 0", [*gd, "--steps", "0"], E),
          ("guide --steps -3", [*gd, "--steps", "-3"], E),
          ("guide --frame-every 0", [*gd, "--frame-every", "0"], E),
          ("guide --px 10", [*gd, "--px", "10"], E),
          ("guide --humans 0", [*gd, "--humans", "0"], E),
          ("guide --compliance 2", [*gd, "--compliance", "2"], E),
          ("guide --compliance nan", [*gd, "--compliance", "nan"], E),
          ("guide --margin -1", [*gd, "--margin", "-1", "--steps", "5"], E),
          ("guide --margin nan", [*gd, "--margin", "nan", "--steps", "5"], E),
          ("guide --modality nosuch", [*gd, "--modality", "nosuch"], E),
          ("guide --type 9", [*gd, "--type", "9"], E),
          ("guide --stream bad", [*gd, "--stream", "human_0"], E),
          ("guide --fig2-step -1", [*gd, "--fig2-step", "-1", "--steps", "5"], E),
          ("guide --out a file", ["guide", "--quiet", "--out", A], E),
          ("guide --out under a file", ["guide", "--quiet", "--out", under], E),
          ("guide --json unwritable", [*gd, "--json", f"{B}/g.json", "--steps", "5"], E),
          ("guide --schema unwritable", ["guide", "--schema", f"{B}/s.json"], E),
          ("guide --schema a folder", ["guide", "--schema", D], E),
          ("guide --guidance binary", [*gd, "--guidance", f["guide_binary"]], E),
          ("guide --guidance list", [*gd, "--guidance", f["study_list"]], E),
          ("guide --guidance missing", [*gd, "--guidance", "nope.yaml"], E),
          ("guide --planner learned no ckpt", [*gd, "--planner", "learned", "--steps", "5"], E),
          ("guide --compare --episodes 0", [*gd, "--compare", "--episodes", "0"], E),
          ("guide --compare --plot unwritable", [*gd, "--compare", "--episodes", "1", "--steps", "5",
                                                 "--plot", f"{B}/c.png"], E),
          ("guide --compare --markdown a folder", [*gd, "--compare", "--episodes", "1", "--steps", "5",
                                                   "--markdown", D], E),
          ("guide --maps-dir missing", [*gd, "--maps-dir", "no_such_dir"], E),
          ("guide config defuse_nan", [*gd, "--config", f["defuse_nan"], "--steps", "5"], E)]
    # study
    st = ["study", "--quiet", "--out", "s"]
    c += [("study --dyads 0", [*st, "--dyads", "0"], E),
          ("study --dyads -1", [*st, "--dyads", "-1"], E),
          ("study --steps 0", [*st, "--steps", "0"], E),
          ("study --workers 0", [*st, "--workers", "0", "--dyads", "1"], E),
          ("study --window-s 0", [*st, "--window-s", "0"], E),
          ("study --window-s nan", [*st, "--window-s", "nan"], E),
          ("study --max-lag 0", [*st, "--max-lag", "0"], E),
          ("study --test nosuch", [*st, "--test", "nosuch"], E),
          ("study --conditions 9", [*st, "--conditions", "9"], E),
          ("study --conditions x", [*st, "--conditions", "x"], E),
          ("study --balance nosuch", [*st, "--balance", "nosuch"], E),
          ("study --report missing", [*st, "--report", "nope.json"], E),
          ("study --report binary", [*st, "--report", f["report_binary"]], E),
          ("study --report a list", [*st, "--report", f["report_list"]], E),
          ("study --out a file", ["study", "--quiet", "--out", A, "--dyads", "1"], E),
          ("study --out under a file", ["study", "--quiet", "--out", under, "--dyads", "1"], E),
          ("study --json unwritable", [*st, "--json", f"{B}/s.json", "--dyads", "1"], E),
          ("study --study binary", [*st, "--study", f["binary"]], E),
          ("study --study list", [*st, "--study", f["study_list"]], E),
          ("study --study dyads 0", [*st, "--study", f["study_dyads0"]], E),
          ("study --maps-dir missing", [*st, "--maps-dir", "no_such_dir", "--dyads", "1"], E),
          ("study config lr_inf", [*st, "--config", f["lr_inf"], "--dyads", "1"], E)]
    # replicate: refused before any section runs
    rp = ["replicate", "--quiet", "--out", "r"]
    c += [("replicate no --out", ["replicate"], E),
          ("replicate --out a file", ["replicate", "--quiet", "--out", A], E),
          ("replicate --out under a file", ["replicate", "--quiet", "--out", under], E),
          ("replicate --out unwritable", ["replicate", "--quiet", "--out", f"{B}/r"], E),
          ("replicate --out holds a report", ["replicate", "--quiet", "--out", f["rep_done"]], E),
          ("replicate map missing", [*rp, "--settings", f["rep_nomap"]], E),
          ("replicate --settings seeds 0", [*rp, "--settings", f["rep_seeds0"]], E),
          ("replicate --settings unknown key", [*rp, "--settings", f["rep_unknown"]], E),
          ("replicate --settings binary", [*rp, "--settings", f["binary"]], E),
          ("replicate --settings missing", [*rp, "--settings", "nope.yaml"], E),
          ("replicate --workers 0", [*rp, "--workers", "0"], E),
          ("replicate --task-episodes a folder", [*rp, "--task-episodes", D], E),
          ("replicate --task-episodes of another setting", [*rp, "--quick", "--task-episodes", f["rep_eps"]], E),
          ("replicate --json unwritable", [*rp, "--json", f"{B}/r.json"], E),
          ("replicate --maps-dir missing", [*rp, "--maps-dir", "no_such_dir"], E)]
    # maps fetch: refused before any download (the base URL is a closed local port where one is needed)
    mf = ["maps", "fetch", "--base-url", "http://127.0.0.1:9"]
    c += [("maps fetch no name", ["maps", "fetch"], E),
          ("maps fetch unknown digest", [*mf, "Not_a_known_map", "--dest", "m"], E),
          ("maps fetch --sha256 malformed", [*mf, "Boston_0_1024", "--sha256", "xyz", "--dest", "m"], E),
          ("maps fetch --dest a file", [*mf, "Boston_0_1024", "--dest", A], E),
          ("maps fetch --base-url not a URL", ["maps", "fetch", "Boston_0_1024", "--base-url", "nowhere", "--dest", "m"], E),
          ("maps fetch unreachable", [*mf, "Boston_0_1024", "--dest", "m"], E),
          ("maps fetch name with a path", [*mf, "../evil", "--dest", "m"], E)]
    # serve: only inputs that must stop it before it listens (a good one serves until stopped)
    sv = ["serve", "--log-dir", "sv"]
    c += [("serve --port -1", [*sv, "--port", "-1"], E),
          ("serve --port 70000", [*sv, "--port", "70000"], E),
          ("serve --port abc", [*sv, "--port", "abc"], E),
          ("serve --workers 0", [*sv, "--workers", "0"], E),
          ("serve --max-sessions 0", [*sv, "--max-sessions", "0"], E),
          ("serve --torch-threads 0", [*sv, "--torch-threads", "0"], E),
          ("serve --token-env unset", [*sv, "--token-env"], E),
          ("serve --log-dir a file", ["serve", "--log-dir", A], E),
          ("serve --log-dir under a file", ["serve", "--log-dir", under], E),
          ("serve --schemas a file", ["serve", "--schemas", A], E),
          ("serve --analyse missing", ["serve", "--analyse", "nope.jsonl"], E),
          ("serve --analyse binary", ["serve", "--analyse", f["binary"]], E),
          ("serve --analyse not a log", ["serve", "--analyse", f["report_list"]], E),
          ("serve --host unknown", [*sv, "--host", "no.such.host.invalid", "--port", "0"], E),
          ("serve config lr_inf", [*sv, "--config", f["lr_inf"]], E)]
    return c


def classify(rc: int | None, stderr: str, expect: str) -> str:
    """The outcome of one case (module docstring)."""
    if rc is None:
        return "crash"  # timed out
    if "Traceback (most recent call last)" in stderr:
        return "traceback"
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    if rc == 0:
        return "clear" if expect == "warn" and any("warning:" in ln for ln in lines) else "silent"
    if rc == 2:
        errors = [ln for ln in lines if ln.startswith("hmars: error:") or ln.startswith("hmars ") and ": error:" in ln]
        if len(errors) == 1 and (errors[0].startswith("hmars: error:") and len(lines) == 1
                                 or lines[0].startswith("usage:")):
            return "clear"
        return "unclear"
    return "crash"


MEMORY_GB = "2"


def spawn_case(argv: list[str], cwd: Path, timeout: float) -> tuple[int | None, str, str]:
    """(exit code or None on timeout, stdout, stderr) of ``python -m hmars_rl.cli ARGV``."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HMARS_MAX_MEMORY_GB": MEMORY_GB}
    proc = subprocess.Popen([sys.executable, "-m", "hmars_rl.cli", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, errors="replace", cwd=cwd, env=env,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
        rc = proc.returncode
    except subprocess.TimeoutExpired:
        rc = None
    kill_group(proc.pid)
    if rc is None:
        out, err = proc.communicate()
    return rc, out, err


def kill_group(pid: int) -> None:
    """Kill what is left of a case's session (its worker processes too: they outlive the case)."""
    try:
        os.killpg(pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def _child(argv: list[str], cwd: str, out_path: str, err_path: str) -> None:
    """A forked case: the CLI's main with stdout/stderr in files; exits with its code."""
    import traceback

    os.setsid()  # the case and its workers in a session of their own: killed together
    os.chdir(cwd)
    os.environ["HMARS_MAX_MEMORY_GB"] = MEMORY_GB
    for fd, path in ((1, out_path), (2, err_path)):
        f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.dup2(f, fd)
        os.close(f)
    sys.stdout, sys.stderr = open(1, "w", closefd=False), open(2, "w", closefd=False)
    from hmars_rl.cli import main

    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:
        traceback.print_exc()
        rc = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(int(rc or 0))


def fork_case(argv: list[str], cwd: Path, timeout: float) -> tuple[int | None, str, str]:
    """Like :func:`spawn_case`, in a process forked from this one (module docstring)."""
    import multiprocessing as mp

    with tempfile.TemporaryDirectory(prefix="case_") as d:
        out, err = Path(d) / "out", Path(d) / "err"
        proc = mp.get_context("fork").Process(target=_child, args=(argv, str(cwd), str(out), str(err)))
        proc.start()
        proc.join(timeout)
        rc = None if proc.is_alive() else proc.exitcode
        kill_group(proc.pid)
        proc.join()
        read = lambda p: p.read_text(errors="replace") if p.is_file() else ""  # noqa: E731
        return rc, read(out), read(err)


def run_case(case: tuple[str, list[str], str], cwd: Path, timeout: float, spawn: bool = False) -> dict:
    name, argv, expect = case
    t0 = time.perf_counter()
    rc, out, err = (spawn_case if spawn else fork_case)(argv, cwd, timeout)
    outcome = classify(rc, err, expect)
    tail = [ln for ln in err.splitlines() if ln.strip()][-1:] or [ln for ln in out.splitlines() if ln.strip()][-1:]
    return {"case": name, "verb": argv[0], "argv": argv, "expect": expect, "exit": rc, "outcome": outcome,
            "seconds": round(time.perf_counter() - t0, 2), "last_line": tail[0][:300] if tail else ""}


def table(results: list[dict]) -> str:
    outcomes = ("clear", "traceback", "silent", "unclear", "crash")
    verbs = list(dict.fromkeys(r["verb"] for r in results))
    lines = [f"{'verb':<8} {'cases':>5} " + " ".join(f"{o:>9}" for o in outcomes)]
    for v in [*verbs, "all"]:
        rs = [r for r in results if v in ("all", r["verb"])]
        lines.append(f"{v:<8} {len(rs):>5} " + " ".join(f"{sum(r['outcome'] == o for r in rs):>9}" for o in outcomes))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", default=str(ROOT / "results" / "bad_inputs.json"))
    p.add_argument("--jobs", type=int, default=2, help="cases run side by side")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds per case")
    p.add_argument("--only", default=None, help="run the cases whose name contains this")
    p.add_argument("--spawn", action="store_true", help="a fresh interpreter per case instead of a fork")
    args = p.parse_args(argv)
    if not args.spawn:
        sys.path.insert(0, str(ROOT))
        import hmars_rl.cli  # noqa: F401  imported once, before the forks
    with tempfile.TemporaryDirectory(prefix="hmars_bad_") as tmp:
        tmp_path = Path(tmp)
        todo = [c for c in cases(fixtures(tmp_path)) if not args.only or args.only in c[0]]
        t0 = time.perf_counter()
        with cf.ThreadPoolExecutor(max_workers=args.jobs) as pool:
            results = list(pool.map(lambda c: run_case(c, tmp_path, args.timeout, args.spawn), todo))
    for r in results:
        if r["outcome"] != "clear":
            print(f"{r['outcome']:<9} {r['case']:<40} exit {r['exit']}: {r['last_line'][:120]}")
    print(table(results))
    payload = {"cases": len(results), "wall_s": round(time.perf_counter() - t0, 1),
               "counts": {o: sum(r["outcome"] == o for r in results)
                          for o in ("clear", "traceback", "silent", "unclear", "crash")},
               "results": results}
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(payload, indent=1) + "\n")
    return 0 if payload["counts"]["clear"] == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
