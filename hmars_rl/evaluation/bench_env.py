"""Simulator throughput: env-steps/s and agent-steps/s over batch sizes and maps.

Two figures per case: ``step`` (dynamics, sensing, Bayes update, confirm/defuse, reward,
resets of finished episodes) and ``step+observe`` (plus all PMF-image observations, the masks
and the critic state, as the RL faces produce them). Actions are uniformly random indices,
illegal ones executed as "stay" (the mask check is part of the step). Median over repeats. On
a GPU every timing ends with a synchronisation, and a case that runs out of the device's memory
is reported as such (``"error"``) instead of ending the benchmark.
"""

from __future__ import annotations

import platform
import statistics
import time
from typing import Optional, Sequence

import torch
from tqdm import tqdm

from hmars_rl.envs.config import EnvConfig, MapConfig
from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.factory import build_grid, build_world


def bench_config(map_name: str, maps_dir: Optional[str]) -> EnvConfig:
    """The benchmark's env: 2 drones + 2 humans, sensor radius 3, on the named map."""
    cfg = EnvConfig()
    if map_name == "procedural64":
        cfg.map = MapConfig(source="procedural", generator="city", height=64, width=64, seed=0)
    else:
        cfg.map = MapConfig(source="file", name=map_name, maps_dir=maps_dir)
    cfg.drones.sensor_radius = 3.0
    cfg.humans.sensor_radius = 3.0
    return cfg


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time_steps(core: SearchCore, actions: torch.Tensor, observe: bool) -> float:
    _sync(core.device)
    t0 = time.perf_counter()
    for a in actions:
        res = core.step(a)
        done = res.terminated | res.truncated
        if done.any():
            core.reset(done)
        if observe:
            core.observe()
    _sync(core.device)
    return time.perf_counter() - t0


def _time_case(core: SearchCore, steps: int, repeats: int) -> dict:
    """The ``step`` and ``step+observe`` figures of one simulator (already reset)."""
    b = core.B
    gen = torch.Generator().manual_seed(0)
    actions = torch.randint(0, core.n_actions, (steps, b, core.A), generator=gen).to(core.device)
    _time_steps(core, actions[: max(1, steps // 10)], observe=True)  # warm-up
    row = {}
    for observe in (False, True):
        # Fewer observed steps at large sizes: observing dominates and the median is stable.
        n = steps if not observe else max(10, steps // 10)
        secs = [_time_steps(core, actions[:n], observe) for _ in range(repeats)]
        med = statistics.median(secs)
        key = "step+observe" if observe else "step"
        row[key] = {"env_steps_per_s": round(b * n / med, 1), "agent_steps_per_s": round(b * n * core.A / med, 1),
                    "ms_per_batched_step": round(1000 * med / n, 3)}
    return row


def machine(device: torch.device) -> dict:
    """What ran a benchmark: CPU threads, versions, and the GPU where one was used."""
    out = {"cpus": torch.get_num_threads(), "torch": torch.__version__, "python": platform.python_version(),
           "processor": platform.processor() or platform.machine(), "device": str(device)}
    if device.type == "cuda":
        out["gpu"] = torch.cuda.get_device_name(device)
        out["cuda"] = torch.version.cuda
    return out


def run_env_benchmark(*, batch_sizes: Sequence[int] = (1, 64, 256, 1024), steps: int = 200, repeats: int = 5,
                      maps: Sequence[str] = ("procedural64", "Boston_0_256"), maps_dir: Optional[str] = None,
                      progress: bool = True, device: str | torch.device = "cpu", prior: str = "hotspot") -> dict:
    """Run the throughput benchmark; returns rows of medians plus the machine it ran on.

    :param prior: ``targets.prior`` of the benchmark's env (:func:`bench_config`).
    """
    device = torch.device(device)
    rows = []
    cases = [(m, b) for m in maps for b in batch_sizes]
    worlds = {}
    for m, b in tqdm(cases, desc="env benchmark", disable=not progress):
        cfg = bench_config(m, maps_dir)
        cfg.targets.prior = prior
        if m not in worlds:
            worlds[m] = build_world(build_grid(cfg.map), cfg.hierarchy)
        row = {"map": m, "batch_size": b, "agents": cfg.drones.count + cfg.humans.count, "prior": prior,
               "steps": steps, "repeats": repeats}
        try:
            core = SearchCore(cfg, [worlds[m]], b, device)
            core.reset(seed=0)
            row.update(_time_case(core, steps, repeats))
        except torch.OutOfMemoryError:
            row["error"] = f"out of memory on {device}"
        finally:
            core = None
            if device.type == "cuda":
                torch.cuda.empty_cache()
        rows.append(row)
        if "error" in row:
            if progress:
                tqdm.write(f"{m:>14} B={b:<5} {row['error']}")
            continue
        if progress:
            tqdm.write(f"{m:>14} B={b:<5} step {row['step']['env_steps_per_s']:>12,.0f} env-steps/s   "
                       f"step+observe {row['step+observe']['env_steps_per_s']:>10,.0f}")
    return {"benchmark": "env throughput", "machine": machine(device), "rows": rows}
