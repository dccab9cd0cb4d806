"""Soak: ``hmars train`` on the default config for N minutes, resident memory sampled every minute.

The run is a real ``hmars train`` subprocess (imitation, then MAPPO with as many iterations as
fit; with ``--after-imitation`` MAPPO from the start). Every ``--every`` seconds the resident
set size (VmRSS) of the trainer and of all its child processes is read from ``/proc``. At the
end the trainer gets SIGINT, which must finish its iteration, write a checkpoint and exit 0.

The resident size swings within every iteration (rollout buffers, then update batches), so one
read a minute lands anywhere in that swing. Each sample therefore also holds the maximum of
reads every ``--poll`` seconds over its minute (``trainer_window_max_mib``) and the kernel's
peak so far (VmHWM, ``trainer_peak_mib``). Reported, after minute ``--baseline-min``:

- growth: the largest later value against the value at the baseline (the strict reading), for
  the single reads, the window maxima and the peak;
- trend: the least-squares slope and the median of the last five minutes against the first
  five, which tells a leak from the swing;
- the same within the MAPPO phase after its own first minutes (imitation holds the teacher's
  data, which grows by design with each DAgger round)::

    .venv/bin/python benchmarks/soak_train.py --minutes 30 --after-imitation RUN/imitation.pt --json results/soak_train.json
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml


def status_mib(pid: int, field: str = "VmRSS") -> float:
    """A memory field of /proc/<pid>/status in MiB (VmRSS: resident now; VmHWM: peak resident); 0 when gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    except (FileNotFoundError, ProcessLookupError):
        pass
    return 0.0


def rss_mib(pid: int) -> float:
    return status_mib(pid, "VmRSS")


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (from /proc/<pid>/task/<tid>/children)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*") if Path(f"/proc/{p}/task").is_dir() else []:
            try:
                kids = [int(x) for x in (task / "children").read_text().split()]
            except (FileNotFoundError, ProcessLookupError):
                continue
            out += kids
            todo += kids
    return out


def trend(samples: list[dict], key: str) -> dict:
    """Least-squares slope (MiB per hour) and the median of the last 5 minutes against the first 5."""
    import numpy as np

    if len(samples) < 3:
        return {}
    m = np.array([s["minute"] for s in samples])
    r = np.array([s[key] for s in samples])
    first, last = r[m <= m[0] + 5], r[m >= m[-1] - 5]
    return {"slope_mib_per_hour": float(np.polyfit(m, r, 1)[0] * 60),
            "median_first_5_min_mib": float(np.median(first)), "median_last_5_min_mib": float(np.median(last)),
            "median_growth_pct": float(100 * (np.median(last) - np.median(first)) / np.median(first)),
            "min_mib": float(r.min()), "max_mib": float(r.max())}


def growth(samples: list[dict], key: str) -> float:
    """(max of the later samples - first sample) / first sample, in percent."""
    if len(samples) < 2:
        return float("nan")
    base = samples[0][key]
    return 100.0 * (max(s[key] for s in samples[1:]) - base) / base


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--every", type=float, default=60.0, help="seconds between samples")
    ap.add_argument("--poll", type=float, default=2.0, help="seconds between RSS reads inside a sample's window")
    ap.add_argument("--baseline-min", type=float, default=5.0)
    ap.add_argument("--config", default=None, help="default: configs/default.yaml")
    ap.add_argument("--after-imitation", default=None, metavar="CKPT",
                    help="start MAPPO at once from this imitation checkpoint of the same config (a run's "
                         "imitation.pt) through --resume, so the soak measures the training loop, not "
                         "imitation's data, which grows by design with each DAgger round")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from hmars_rl.config import to_dict
    from hmars_rl.experiment import load_config

    exp = to_dict(load_config(args.config))
    work = Path(tempfile.mkdtemp(prefix="soak_"))
    exp["train"].update(name="soak", runs_dir=str(work))
    exp["train"]["ppo"]["iterations"] = 10**6
    exp["train"]["ppo"]["kl_decay_iterations"] = 20  # as the default: the schedule is not what is soaked
    exp["train"]["eval"]["maps"] = 0
    cfg = work / "soak.yaml"
    cfg.write_text(yaml.safe_dump(exp))
    cmd = [sys.executable, "-m", "hmars_rl.cli", "train", "--config", str(cfg), "--quiet"]
    if args.after_imitation:
        from hmars_rl.trainers.run import start_from_imitation

        start_from_imitation(args.after_imitation, work / "soak", exp)  # this soak's iterations
        (work / "soak" / "imitation.pt").write_bytes(b"")  # marks the phase for the sampler
        cmd.append("--resume")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t0 = time.time()
    samples = []
    while time.time() - t0 < args.minutes * 60:
        # RSS swings within an iteration (rollout buffers, then update batches): keep the window's maximum.
        window_max, t_end = 0.0, min(time.time() + args.every, t0 + args.minutes * 60)
        while time.time() < t_end:
            window_max = max(window_max, rss_mib(proc.pid))
            time.sleep(min(args.poll, max(0.0, t_end - time.time())))
        if proc.poll() is not None:
            raise SystemExit(f"the trainer exited early with {proc.returncode}:\n{proc.stdout.read()}")
        kids = descendants(proc.pid)
        s = {"minute": round((time.time() - t0) / 60, 2), "trainer_mib": rss_mib(proc.pid),
             "trainer_window_max_mib": max(window_max, rss_mib(proc.pid)),
             "trainer_peak_mib": status_mib(proc.pid, "VmHWM"),
             "children_mib": sum(rss_mib(k) for k in kids), "children": len(kids),
             "phase": "mappo" if (work / "soak" / "imitation.pt").exists() else "imitation",
             "load": os.getloadavg()[0]}
        s["total_mib"] = s["trainer_mib"] + s["children_mib"]
        samples.append(s)
        print(json.dumps(s), flush=True)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=600)
    ckpts = sorted((work / "soak" / "checkpoints").glob("ckpt_*.pt"))
    later = [s for s in samples if s["minute"] >= args.baseline_min]
    mappo = [s for s in samples if s["phase"] == "mappo"]
    settled = [s for s in mappo if s["minute"] >= mappo[0]["minute"] + args.baseline_min] if mappo else []
    result = {
        "benchmark": f"soak: hmars train, default config, {args.minutes:g} min, RSS every {args.every:g} s",
        "command": " ".join(["benchmarks/soak_train.py", *sys.argv[1:]]),
        "samples": samples, "sigint_exit_code": proc.returncode, "checkpoints_left": [p.name for p in ckpts],
        "last_output": out.strip().splitlines()[-3:],
        "trainer_growth_after_baseline_pct": growth(later, "trainer_mib"),
        "total_growth_after_baseline_pct": growth(later, "total_mib"),
        "trainer_growth_within_mappo_pct": growth(mappo, "trainer_mib"),
        "trainer_trend_after_baseline": trend(later, "trainer_mib"),
        "trainer_window_max_growth_after_baseline_pct": growth(later, "trainer_window_max_mib"),
        "trainer_window_max_trend_after_baseline": trend(later, "trainer_window_max_mib"),
        "trainer_peak_growth_after_baseline_pct": growth(later, "trainer_peak_mib"),
        "trainer_growth_mappo_after_its_first_baseline_min_pct": growth(settled, "trainer_mib"),
        "trainer_trend_mappo_after_its_first_baseline_min": trend(settled, "trainer_mib"),
        "mappo_from_minute": mappo[0]["minute"] if mappo else None,
        "when": time.strftime("%Y-%m-%d %H:%M"),
    }
    print(json.dumps({k: v for k, v in result.items() if k != "samples"}, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
