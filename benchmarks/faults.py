"""The fault-injection benchmark (issue 32): `python benchmarks/faults.py --json results/faults.json`.

A small training run (imitation in three stages, then MAPPO with a checkpoint every two
iterations) is trained once without faults: the reference. Then each trial trains the same run
and, at a random moment (uniform over the reference's wall time), injects one fault:

* ``sigkill``: kill -9;
* ``sigint`` / ``sigterm``: Ctrl-C and what ``timeout`` or a scheduler sends;
* ``corrupt``: kill -9, then damage the newest checkpoint (a flipped byte, a truncation or a
  file of zeros, in turn);
* ``diskfull``: the run folder lies on its own small tmpfs, which a filler file fills up; the
  filler is removed before resuming (needs root to mount; skipped and said so otherwise).

It then continues the run as a user would: ``hmars train --resume`` when the run folder holds
a checkpoint, the same command again when it holds none, until the run ends. A trial records:

* ``identical``: the final checkpoint's parameters and counters equal the reference's;
* ``lost_checkpoints``: checkpoints that were complete on disk at the fault (polled every
  20 ms) and newer than the one the run resumed from. 0 means at most the interval under way
  was lost (at most one checkpoint interval); a corrupted checkpoint is itself one lost
  interval, so ``corrupt`` trials lose at most that one and the interval under way;
* ``corrupt_loaded``: the resumed run started from the damaged file (it must skip it);
* ``leftover_tmp``: temporary files left in the run folder;
* ``after_phase``: the phase of the newest checkpoint before the fault (``start``: none yet,
  ``cloning``: an imitation stage's, ``imitation``: imitation's end, ``mappo``).

Fault moments are drawn over 1.5 times the reference's wall time (a trial on a loaded machine
runs slower); a trial whose run ended first is redrawn.

Each run is a process forked from this one after it imported ``hmars_rl`` (the CLI's ``main``
with the run's arguments), so a trial pays no interpreter start; it gets real signals.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import torch
import yaml
from tqdm import tqdm

from hmars_rl.cli.main import main
from hmars_rl.errors import CheckpointError
from hmars_rl.policies.checkpoint import load_checkpoint
from hmars_rl.trainers.run import checkpoint_files

KINDS = ("sigkill", "sigint", "sigterm", "corrupt", "diskfull")

CONFIG = {
    "env": {"map": {"height": 24, "width": 24}, "observation": {"global_size": 12}, "max_steps": 30},
    "train": {"name": "f", "train_maps": 1, "checkpoint_every": 2, "threads": 1,
              "teacher": {"envs": 2, "steps": 40, "bc_epochs": 2, "dagger_rounds": 2, "dagger_epochs": 1,
                          "workers": 1},
              "ppo": {"iterations": 12, "envs": 2, "rollout_steps": 16, "minibatch_size": 32,
                      "critic_warmup_iterations": 1},
              "eval": {"maps": 0}},
}


def launch(config: Path, *extra: str, log: Path) -> int:
    """``hmars train --config config --quiet extra`` in a forked child; returns its pid."""
    pid = os.fork()
    if pid == 0:  # the child: the CLI, its output to ``log``
        code = 1
        try:
            fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            code = main(["train", "--config", str(config), "--quiet", *extra])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        except BaseException:  # noqa: BLE001 - what the interpreter would print, then its exit code
            traceback.print_exc()
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    return pid


def complete_checkpoints(folder: Path) -> dict[str, tuple[int, str]]:
    """Checkpoints on disk now that load, by name: their frame counters and phases."""
    out = {}
    for path in checkpoint_files(folder) if folder.is_dir() else []:
        try:
            c = load_checkpoint(path)["counters"]
        except (CheckpointError, OSError):
            continue
        out[path.name] = (c["frames"] + c["teacher_samples"], c["phase"])
    return out


def wait(pid: int, timeout: float) -> int | None:
    """The exit code of child ``pid`` (128 + signal if killed), or None if it is still running."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status) if os.WIFEXITED(status) else 128 + os.WTERMSIG(status)
        time.sleep(0.02)
    return None


def final_state(run: Path) -> tuple[dict, dict]:
    payload = load_checkpoint(checkpoint_files(run / "checkpoints")[-1])
    return payload["policy"], {k: v for k, v in payload["counters"].items() if k != "wall_s"}


def same(a: tuple[dict, dict], b: tuple[dict, dict]) -> bool:
    return a[1] == b[1] and a[0].keys() == b[0].keys() and all(torch.equal(a[0][k], b[0][k]) for k in a[0])


def damage(path: Path, how: int) -> str:
    raw = bytearray(path.read_bytes())
    if how == 0:
        raw[len(raw) // 2] ^= 0x40
        what = "flipped byte"
    elif how == 1:
        raw = raw[: len(raw) // 2]
        what = "truncated"
    else:
        raw = bytearray(len(raw))
        what = "zeros"
    path.write_bytes(bytes(raw))
    return what


def write_config(folder: Path) -> Path:
    cfg = dict(CONFIG, train=dict(CONFIG["train"], runs_dir=str(folder / "runs")))
    path = folder / "faults.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def can_mount() -> bool:
    probe = Path(tempfile.mkdtemp(prefix="hmars_mount_"))
    try:
        ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(probe)],
                            capture_output=True, check=False).returncode == 0
        if ok:
            subprocess.run(["umount", str(probe)], check=True)
        return ok
    except FileNotFoundError:
        return False
    finally:
        shutil.rmtree(probe, ignore_errors=True)


def fill(folder: Path) -> Path:
    """A file filling ``folder``'s file system to the last byte."""
    filler = folder / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
    try:
        for size in (1 << 16, 1 << 10, 1):  # big blocks, then the last partial ones
            try:
                while True:
                    os.write(fd, b"\0" * size)
            except OSError:
                pass
    finally:
        os.close(fd)
    return filler


def trial(i: int, kind: str, at: float, root: Path, reference: tuple[dict, dict], mount_mb: int) -> dict:
    folder = root / f"trial_{i:02d}"
    (folder / "runs").mkdir(parents=True)
    if kind == "diskfull":  # the runs folder only: the log beside it must still take the run's last words
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={mount_mb}m", "tmpfs", str(folder / "runs")], check=True)
    try:
        config = write_config(folder)
        run, ck, log = folder / "runs" / "f", folder / "runs" / "f" / "checkpoints", folder / "log.txt"
        pid = launch(config, log=log)
        t0, seen, code, filler = time.time(), {}, None, None
        while time.time() - t0 < at:  # poll what is on disk until the moment of the fault
            seen.update(complete_checkpoints(ck))
            code = wait(pid, 0.02)
            if code is not None:
                break
        if code is not None:  # the run ended before the fault: nothing was injected
            return {"trial": i, "kind": kind, "at_s": at, "injected": False}
        seen.update(complete_checkpoints(ck))
        damaged = None
        if kind in ("sigkill", "corrupt"):
            os.kill(pid, signal.SIGKILL)
        elif kind in ("sigint", "sigterm"):
            os.kill(pid, signal.SIGINT if kind == "sigint" else signal.SIGTERM)
        else:
            filler = fill(folder / "runs")
        code = wait(pid, 600)
        if code is None:
            os.kill(pid, signal.SIGKILL)
            wait(pid, 10)
            code = "hung"
        if kind == "corrupt" and checkpoint_files(ck):
            newest = checkpoint_files(ck)[-1]
            damaged = (newest.name, damage(newest, i % 3))
        if filler is not None:
            filler.unlink()
        leftover = [str(p.relative_to(folder)) for p in folder.rglob("*.tmp")]
        said = log.read_text().strip().splitlines()[-1:] if log.exists() else []  # how the faulted run ended
        resumed_from, runs, text = None, 0, ""
        how: list[str] = []
        while True:  # continue as a user would, until the run ends
            has = bool(checkpoint_files(ck))
            before = log.stat().st_size if log.exists() else 0
            how = ["--resume"] if has else []
            if runs and "no readable checkpoint" in text:
                how = ["--overwrite"]  # what the refusal says to do
            pid = launch(config, *how, log=log)
            end = wait(pid, 900)
            runs += 1
            text = log.read_text()[before:]
            if has and resumed_from is None and "resuming " in text:
                resumed_from = text.split("resuming ")[1].split(":")[0]
            if end == 0 or runs >= 3:
                break
        if resumed_from == "imitation.pt":
            c = load_checkpoint(run / "imitation.pt")["counters"]
            resumed_frames = c["frames"] + c["teacher_samples"]
        else:
            resumed_frames = int(resumed_from.split("_")[1].split(".")[0]) if resumed_from else 0
        lost = sum(1 for frames, _ in seen.values() if frames > resumed_frames)
        phase = max(seen.values())[1] if seen else "start"  # of the newest checkpoint before the fault
        return {"trial": i, "kind": kind, "at_s": round(at, 2), "injected": True, "exit_code": code,
                "last_line": said[0] if said else "", "then": how,
                "checkpoints_at_fault": sorted(f for f, _ in seen.values()), "after_phase": phase, "resumed_from": resumed_from,
                "damaged": damaged, "corrupt_loaded": bool(damaged) and resumed_from == damaged[0],
                "lost_checkpoints": lost, "leftover_tmp": leftover, "finished": end == 0,
                "identical": end == 0 and same(final_state(run), reference)}
    finally:
        if kind == "diskfull":
            subprocess.run(["umount", "-l", str(folder / "runs")], check=False)


def summary(trials: list[dict]) -> dict:
    done = [t for t in trials if t["injected"]]
    phases = {p: sum(t["after_phase"] == p for t in done) for p in ("start", "cloning", "imitation", "mappo")}
    by_kind = {}
    for kind in KINDS:
        ts = [t for t in done if t["kind"] == kind]
        if ts:
            by_kind[kind] = {"trials": len(ts), "identical": sum(t["identical"] for t in ts),
                             "max_lost_checkpoints": max(t["lost_checkpoints"] for t in ts),
                             "corrupt_loaded": sum(t["corrupt_loaded"] for t in ts),
                             "leftover_tmp": sum(bool(t["leftover_tmp"]) for t in ts)}
    allowed = {k: (1 if k == "corrupt" else 0) for k in KINDS}
    return {"trials": len(done), "identical": sum(t["identical"] for t in done),
            "corrupt_loaded": sum(t["corrupt_loaded"] for t in done),
            "lost_within_bound": all(t["lost_checkpoints"] <= allowed[t["kind"]] for t in done),
            "leftover_tmp": sum(bool(t["leftover_tmp"]) for t in done), "after_phase": phases, "by_kind": by_kind}


def run_benchmark(trials: int, seed: int, mount_mb: int, keep: bool, kinds: tuple[str, ...] = KINDS) -> dict:
    root = Path(tempfile.mkdtemp(prefix="hmars_faults_"))
    try:
        ref_dir = root / "reference"
        ref_dir.mkdir()
        config = write_config(ref_dir)
        t0 = time.time()
        pid = launch(config, log=ref_dir / "log.txt")
        code = wait(pid, 1800)
        wall = time.time() - t0
        if code != 0:
            raise SystemExit(f"the reference run failed (exit {code}): {(ref_dir / 'log.txt').read_text()[-2000:]}")
        reference = final_state(ref_dir / "runs" / "f")
        mountable = "diskfull" in kinds and can_mount()
        asked, kinds = kinds, [k for k in kinds if k != "diskfull" or mountable]
        rng = random.Random(seed)
        out, i = [], 0
        bar = tqdm(total=trials, desc="fault trials")
        while sum(t["injected"] for t in out) < trials and i < 2 * trials:
            kind = kinds[i % len(kinds)]
            # past the reference's length too: a loaded machine runs the trials slower than the reference
            t = trial(i, kind, rng.uniform(0.05, 1.5) * wall, root, reference, mount_mb)
            out.append(t)
            bar.update(int(t["injected"]))
            i += 1
        bar.close()
        return {"command": "python benchmarks/faults.py", "config": CONFIG, "seed": seed,
                "reference_wall_s": round(wall, 1), "kinds": kinds,
                "skipped_kinds": [k for k in asked if k not in kinds], "summary": summary(out), "trials": out,
                "workdir": str(root) if keep else None}
    finally:
        if not keep:
            shutil.rmtree(root, ignore_errors=True)


def parse(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=20, help="faults injected (trials whose run ended first are redrawn)")
    p.add_argument("--seed", type=int, default=0, help="of the fault moments")
    p.add_argument("--mount-mb", type=int, default=48, help="size of the tmpfs of a diskfull trial")
    p.add_argument("--json", default=None, metavar="PATH", help="write the results here")
    p.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS), help="the faults to inject, in turn")
    p.add_argument("--keep", action="store_true", help="keep the scratch folders (their path is in the JSON)")
    args = p.parse_args(argv)
    if args.trials < 1:
        p.error(f"--trials: must be >= 1, got {args.trials}")
    return args


if __name__ == "__main__":
    args = parse()
    result = run_benchmark(args.trials, args.seed, args.mount_mb, args.keep, tuple(args.kinds))
    text = json.dumps(result, indent=1)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
    print(json.dumps(result["summary"], indent=1))
