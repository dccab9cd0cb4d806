"""hmars serve on loopback: round trip per tick, a soak, and kill -9 + restart (issue 30).

A service in its own process (``hmars serve --port 0``), clients in threads of this one, each
playing sessions on ``Boston_0_256`` with H-MARS, 2 drones and 2 simulated humans
(:class:`~hmars_rl.service.client.GuidedHuman`, compliance 0.9). Measured:

1. round trip (send tick -> reply parsed) per tick, p50 / p95, one session back to back;
2. the same with 8 concurrent sessions, back to back (every client sends its next tick as soon
   as its reply is in: the service's worst case) and paced (each session one tick every
   ``--pace-ms``, as a game that ticks on a clock);
3. a soak: 4 sessions ticking paced for ``--soak-s`` seconds (a session that ends is replaced);
   the service's resident memory sampled; growth = the last fifth's mean over the first
   fifth's after warm-up; dropped ticks = ticks without a reply or with an error;
4. kill -9 of the service in the middle of 2 sessions, a restart on the same log folder: each
   session must resume at the last tick its client got a reply for, with the same state.

Every loop is bounded. Targets (issue 30): p95 <= 20 ms at 1 session, <= 50 ms at 8; memory
growth <= 5 %, no dropped tick; resume at the last logged tick, nothing lost.

    python benchmarks/service_latency.py --json results/service_latency.json
    python benchmarks/service_latency.py --parts latency --baseline-root ../main_checkout   # main, this, main
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Optional

import numpy as np

from hmars_rl.experiment import load_config
from hmars_rl.service.client import GuidedHuman, ServiceClient, client_map
from hmars_rl.service.log import canonical
from hmars_rl.service.protocol import CLIENT_ADAPTER
from hmars_rl.service.workers import SessionStore, settle_gc

ROOT = Path(__file__).resolve().parents[1]
MAP = "Boston_0_256"


PROCESSES = False  # --processes: the sessions in worker processes
OPEN_EXTRA: dict = {}  # --heatmap, --heatmap-encoding: the sessions' streams and encoding


def start_service(log_dir: str, workers: int, timeout_s: float = 300.0, root: Path = ROOT) -> tuple[subprocess.Popen, int]:
    """``hmars serve`` of the checkout ``root`` (its own code: ``--baseline-root`` runs another)."""
    cmd = [sys.executable, "-m", "hmars_rl.cli", "serve", "--port", "0", "--log-dir", log_dir,
           "--workers", str(workers)] + (["--processes"] if PROCESSES else [])
    proc = subprocess.Popen(cmd, cwd=root, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONPATH": str(root)})
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            raise RuntimeError(f"the service exited with {proc.returncode}")
        m = re.search(r"listening on ws://[^:]+:(\d+)", line)
        if m:
            threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()  # drain
            return proc, int(m.group(1))
    proc.kill()
    raise TimeoutError("the service did not start")


def rss_mb(pid: int) -> float:
    """Resident memory of process ``pid`` and its children (the worker processes), MB."""
    total = 0.0
    for p in [pid] + [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]:
        for line in Path(f"/proc/{p}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                total += int(line.split()[1]) / 1024.0
    return total


def cpu_s(pid: int) -> float:
    """CPU seconds (user + system) process ``pid`` and its children (the worker processes) used
    so far: the service's own work per tick, which the machine's load does not stretch."""
    total = 0.0
    for p in [pid] + [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]:
        fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def open_message(session: str, seed: int, max_steps: int = 300) -> dict:
    return {"type": "open", "session": session, "map": {"name": MAP}, "team": {"drones": 2, "humans": 2},
            "planner": "hmars", "seed": seed, "max_steps": max_steps, **OPEN_EXTRA}


class Player:
    """One client connection playing one session after another, tick by tick."""

    def __init__(self, url: str, name: str, seed: int, free_cache: dict, max_steps: int = 300):
        self.client = ServiceClient(url, timeout_s=120)
        self.name, self.seed, self.free_cache, self.max_steps = name, seed, free_cache, max_steps
        self.episodes, self.round_trip_s, self.errors, self.lost = 0, [], 0, 0
        self.new_session()

    def new_session(self) -> None:
        if self.episodes:  # an ended session stays open (resumable) until its client closes it
            self.client.request({"type": "close", "session": self.sid})
        self.sid = f"{self.name}-{self.episodes}"
        self.msg = open_message(self.sid, self.seed + 1000 * self.episodes, self.max_steps)
        self.state = self.client.request(self.msg)
        if "free" not in self.free_cache:
            self.free_cache["free"] = client_map(self.msg, self.state)
        self.humans = {n: GuidedHuman(0.9, seed=self.seed * 10 + i) for i, n in enumerate(["human_0", "human_1"])}
        self.episodes += 1

    def tick(self) -> dict:
        s = self.state
        if s["terminated"] or s["truncated"]:
            self.new_session()
            s = self.state
        where = {a["name"]: a["position"] for a in s["agents"]}
        info = s.get("map") or self.info
        self.info = info
        moves = {n: h.act_on_message(s["guidance"][n], where[n], self.free_cache["free"], info["connectivity"],
                                     info["defuse_action"]) for n, h in self.humans.items()}
        tick = {"type": "tick", "session": self.sid, "t": s["t"], "humans": moves}
        t0 = time.perf_counter()
        try:
            reply = self.client.request(tick, check=False)
        except Exception:  # noqa: BLE001 - a tick without a reply is what the soak counts
            self.lost += 1
            raise
        self.round_trip_s.append(time.perf_counter() - t0)
        if reply["type"] == "error":
            self.errors += 1
        else:
            self.state = reply
        return reply


def percentiles(xs: list[float]) -> dict:
    a = np.asarray(xs) * 1000
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p95_ms": float(np.percentile(a, 95)),
            "max_ms": float(a.max()), "mean_ms": float(a.mean())}


def run_players(url: str, n: int, ticks: int, pace_s: float, seed: int, free_cache: dict, prefix: str,
                pid: Optional[int] = None) -> tuple[list[Player], Optional[float]]:
    """``n`` players of ``ticks`` ticks each, and the CPU seconds service ``pid`` spent on the
    ticks (their sessions opened before the count starts; None without ``pid``)."""
    players = [Player(url, f"{prefix}{i}", seed + i, free_cache) for i in range(n)]
    cpu0 = cpu_s(pid) if pid else None

    def loop(p: Player) -> None:
        for k in range(ticks):
            t_next = time.perf_counter() + pace_s
            p.tick()
            if pace_s:
                time.sleep(max(0.0, t_next - time.perf_counter()))

    threads = [threading.Thread(target=loop, args=(p,)) for p in players]
    for th in threads:
        th.start()
    for th in threads:
        th.join(600)
    return players, (cpu_s(pid) - cpu0 if pid else None)


def in_process(ticks: int) -> dict:
    """The same session's ticks without the service (planner, guidance, simulator step only),
    measured now: the round trips above this are the service's own cost at this machine load."""
    exp = load_config()
    store = SessionStore(tempfile.mkdtemp(), False, exp.env, exp.guidance)
    s = store.open_session(CLIENT_ADAPTER.validate_python({**open_message("local", 1), "session": "local"}))
    settle_gc()  # as the service does after an open
    humans = {n: GuidedHuman(0.9, seed=10 + i) for i, n in enumerate(["human_0", "human_1"])}
    free = s.world.grid.free
    times, cpu = [], 0.0
    for _ in range(ticks):
        if s.over:
            break
        where = {a["name"]: a["position"] for a in s.state()["agents"]}
        moves = {n: h.act_on_message(s.guidance[n], where[n], free, s.config.map.connectivity, s.core.defuse_action)
                 for n, h in humans.items()}
        msg = CLIENT_ADAPTER.validate_python({"type": "tick", "session": "local", "t": s.t, "humans": moves})
        t0, c0 = time.perf_counter(), time.thread_time()
        s.tick(msg)
        times.append(time.perf_counter() - t0)
        cpu += time.thread_time() - c0
    return percentiles(times) | {"cpu_ms_per_tick": 1000 * cpu / len(times)}


def latency(args, url: str, free: dict, pid: int, with_in_process: bool = True) -> dict:
    """The round trips (and the service's CPU ms per tick, ``cpu_ms_per_tick``) of each run."""
    out = {"in_process_tick": in_process(args.ticks // 2)} if with_in_process else {}
    warm, _ = run_players(url, 1, 20, 0.0, 900, free, "warm")
    warm[0].client.close()
    p, cpu = run_players(url, 1, args.ticks, 0.0, 1, free, "one", pid)
    out["1_session"] = percentiles(p[0].round_trip_s) | {"errors": p[0].errors,
                                                        "cpu_ms_per_tick": 1000 * cpu / len(p[0].round_trip_s)}
    p[0].client.close()
    for mode, pace in (("back_to_back", 0.0), ("paced", args.pace_ms / 1000)):
        ps, cpu = run_players(url, 8, args.ticks // 2, pace, 100 if mode == "paced" else 10, free, f"{mode[:4]}8-", pid)
        n = sum(len(q.round_trip_s) for q in ps)
        out[f"8_sessions_{mode}"] = percentiles([x for q in ps for x in q.round_trip_s]) | {
            "errors": sum(q.errors for q in ps), "pace_ms": pace * 1000, "cpu_ms_per_tick": 1000 * cpu / n,
            "per_session_p95_ms": [percentiles(q.round_trip_s)["p95_ms"] for q in ps]}
        for q in ps:
            q.client.close()
    return out


def soak(args, url: str, pid: int, free: dict) -> dict:
    players = [Player(url, f"soak{i}-", 500 + i, free, args.soak_steps) for i in range(4)]
    stop = time.monotonic() + args.soak_s
    samples: list[tuple[float, float]] = []
    t_start = time.monotonic()

    def loop(p: Player) -> None:
        while time.monotonic() < stop:
            t_next = time.perf_counter() + args.pace_ms / 1000
            try:
                p.tick()
            except Exception:  # noqa: BLE001 - counted in p.lost
                return
            time.sleep(max(0.0, t_next - time.perf_counter()))

    threads = [threading.Thread(target=loop, args=(p,)) for p in players]
    for th in threads:
        th.start()
    while time.monotonic() < stop:
        samples.append((time.monotonic() - t_start, rss_mb(pid)))
        time.sleep(min(5.0, max(0.5, args.soak_s / 60)))
    for th in threads:
        th.join(120)
    rss = np.array([m for _, m in samples])
    k = max(1, len(rss) // 5)
    first, last = float(rss[k:2 * k].mean() if len(rss) >= 3 * k else rss[:k].mean()), float(rss[-k:].mean())
    ticks = sum(len(p.round_trip_s) for p in players)
    result = {"seconds": args.soak_s, "sessions": 4, "pace_ms": args.pace_ms, "ticks": ticks,
              "episodes": sum(p.episodes for p in players), "errors": sum(p.errors for p in players),
              "dropped": sum(p.lost for p in players), "rss_mb_first": first, "rss_mb_last": last,
              "growth": (last - first) / first, "rss_samples": samples,
              "round_trip": percentiles([x for p in players for x in p.round_trip_s])}
    for p in players:
        p.client.close()
    return result


def strip(reply: dict) -> dict:
    """The state fields of a reply (what a resumed session must give again)."""
    return {k: v for k, v in reply.items() if k not in ("type", "id", "replayed", "protocol", "map", "planner", "seed")}


def kill_and_resume(args, log_dir: str, free: dict) -> dict:
    proc, port = start_service(log_dir, args.workers)
    url = f"ws://127.0.0.1:{port}"
    players = [Player(url, f"kill{i}-", 700 + i, free) for i in range(2)]
    for _ in range(args.kill_after):
        for p in players:
            p.tick()
    last = {p.sid: p.state for p in players}
    # One more tick in flight when the service dies: sent, never answered.
    for p in players:
        where = {a["name"]: a["position"] for a in p.state["agents"]}
        p.client.send({"type": "tick", "session": p.sid, "t": p.state["t"],
                       "humans": {n: {"position": where[n]} for n in ("human_0", "human_1")}})
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(30)
    t0 = time.perf_counter()
    proc, port = start_service(log_dir, args.workers)
    restart_s = time.perf_counter() - t0
    out = {"ticks_before_kill": args.kill_after, "restart_s": restart_s, "sessions": {}}
    try:
        with ServiceClient(f"ws://127.0.0.1:{port}", timeout_s=120) as client:
            for sid, before in last.items():
                r = client.request({"type": "resume", "session": sid})
                # The tick in flight at the kill was logged (t one further) or not (the same state).
                same = r["t"] == before["t"] + 1 or canonical(strip(r)) == canonical(strip(before))
                out["sessions"][sid] = {"acked_t": before["t"], "resumed_t": r["t"], "same_state": same}
                ok = client.request({"type": "tick", "session": sid, "t": r["t"], "humans": {
                    n: {"position": [a["position"] for a in r["agents"] if a["name"] == n][0]} for n in ("human_0", "human_1")}})
                out["sessions"][sid]["next_t"] = ok["t"]
    finally:
        proc.terminate()
        proc.wait(30)
    out["ok"] = all(s["resumed_t"] in (s["acked_t"], s["acked_t"] + 1) and s["same_state"] and s["next_t"] == s["resumed_t"] + 1
                    for s in out["sessions"].values())
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=200, help="ticks of the 1-session run (8 sessions: half each)")
    ap.add_argument("--pace-ms", type=float, default=500.0, help="paced runs and the soak: one tick per session every this")
    ap.add_argument("--soak-s", type=float, default=300.0, help="soak length (issue 30 asks 1800)")
    ap.add_argument("--kill-after", type=int, default=30, help="ticks per session before the kill -9")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--processes", action="store_true", help="the service's sessions in worker processes")
    ap.add_argument("--parts", default="latency,soak,kill", help="which parts to run (comma-separated)")
    ap.add_argument("--soak-steps", type=int, default=100, help="max_steps of the soak's sessions (each end: close, open anew)")
    ap.add_argument("--baseline-root", default=None,
                    help="another checkout (e.g. a git worktree of main): its service's latency first, in the same run")
    ap.add_argument("--heatmap", type=int, default=None, help="both humans' heatmap type (1 state PMF: 4096 cells a message)")
    ap.add_argument("--heatmap-encoding", choices=("json", "packed"), default=None, help="the sessions' heatmap encoding")
    ap.add_argument("--json", default="results/service_latency.json")
    args = ap.parse_args()
    global PROCESSES
    PROCESSES = args.processes
    if args.heatmap is not None:
        OPEN_EXTRA["streams"] = [{"human": h, "heatmap": args.heatmap} for h in ("human_0", "human_1")]
    if args.heatmap_encoding is not None:
        OPEN_EXTRA["heatmap_encoding"] = args.heatmap_encoding
    free: dict = {}
    result: dict = {"map": MAP, "team": "2 drones + 2 humans", "planner": "hmars", "workers": args.workers,
                    "open_extra": OPEN_EXTRA,
                    "backend": "processes" if args.processes else "threads",
                    "cpus": os.cpu_count(), "load_before": os.getloadavg()}
    compare = bool(args.baseline_root) and "latency" in args.parts.split(",")

    def baseline(key: str, tmp: str) -> None:
        """The latency runs against the other checkout's service, at the load of the moment."""
        proc, port = start_service(str(Path(tmp) / key), args.workers, root=Path(args.baseline_root))
        try:
            result[key] = latency(args, f"ws://127.0.0.1:{port}", free, proc.pid, with_in_process=False)
            print(json.dumps({key: result[key]}, indent=1), flush=True)
        finally:
            proc.terminate()
            proc.wait(30)

    with tempfile.TemporaryDirectory() as tmp:
        if compare:  # baseline, this checkout, baseline again: a drift of the load shows as two baselines apart
            result["baseline_root"] = str(args.baseline_root)
            baseline("latency_baseline", tmp)
        proc, port = start_service(str(Path(tmp) / "logs"), args.workers)
        url = f"ws://127.0.0.1:{port}"
        parts = set(args.parts.split(","))
        try:
            if "latency" in parts:
                result["latency"] = latency(args, url, free, proc.pid)
                print(json.dumps(result["latency"], indent=1), flush=True)
            if "soak" in parts:
                result["soak"] = soak(args, url, proc.pid, free)
                print(json.dumps({k: v for k, v in result["soak"].items() if k != "rss_samples"}, indent=1), flush=True)
        finally:
            proc.terminate()
            proc.wait(30)
        if compare:
            baseline("latency_baseline_after", tmp)
        if "kill" in parts:
            result["kill_restart"] = kill_and_resume(args, str(Path(tmp) / "kill_logs"), free)
            print(json.dumps(result["kill_restart"], indent=1), flush=True)
    result["load_after"] = os.getloadavg()
    if compare:  # against the mean of the two baselines
        result["ratio_to_baseline"] = {
            row: {q: 2 * result["latency"][row][q] / (base[q] + result["latency_baseline_after"][row][q])
                  for q in ("p50_ms", "p95_ms", "cpu_ms_per_tick")}
            for row, base in result["latency_baseline"].items()}
        print(json.dumps({"ratio_to_baseline": result["ratio_to_baseline"]}, indent=1))
    lat, soaked, kill = result.get("latency"), result.get("soak"), result.get("kill_restart")
    result["targets"] = {
        "p95_1_session_le_20ms": lat["1_session"]["p95_ms"] <= 20.0 if lat else None,
        "p95_8_sessions_paced_le_50ms": lat["8_sessions_paced"]["p95_ms"] <= 50.0 if lat else None,
        "p95_8_sessions_back_to_back_le_50ms": lat["8_sessions_back_to_back"]["p95_ms"] <= 50.0 if lat else None,
        "soak_growth_le_5pct": soaked["growth"] <= 0.05 if soaked else None,
        "soak_no_dropped_tick": soaked["dropped"] == 0 and soaked["errors"] == 0 if soaked else None,
        "kill_resume": kill["ok"] if kill else None,
    }
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result["targets"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
