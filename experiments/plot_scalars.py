"""TensorBoard scalars of several runs against the iteration, one panel per tag, for a figure
in the docs (what located the long run's late collapse, CHANGELOG.md)::

    .venv/bin/python experiments/plot_scalars.py long=runs/long_deadlock anneal=runs/long_variants/anneal \\
        --tags losses/drones/cell_kl_teacher charts/episode_defused --last 200 --smooth 10 --out out/long_lr_schedule.png

A run is ``LABEL=FOLDER`` (every ``events.out.tfevents.*`` in the folder, later files overriding
earlier ones at the same step). ``--last N`` keeps each run's last N steps, renumbered from 0
(steps by value: ``charts/episode_*`` skips iterations in which no episode ended). ``--smooth K``
draws a trailing mean of K steps over the raw points.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def read_scalars(folder: str, tag: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of ``tag`` in every event file of ``folder``, sorted by step."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    values: dict[int, float] = {}
    files = sorted(Path(folder).glob("events.out.tfevents.*"))
    if not files:
        raise SystemExit(f"{folder}: no TensorBoard event files")
    for f in files:
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        if tag in acc.Tags()["scalars"]:
            values.update({e.step: e.value for e in acc.Scalars(tag)})
    if not values:
        raise SystemExit(f"{folder}: no scalar {tag!r}")
    steps = np.array(sorted(values))
    return steps, np.array([values[s] for s in steps])


def trailing_mean(x: np.ndarray, k: int) -> np.ndarray:
    if k <= 1:
        return x
    c = np.cumsum(np.concatenate([[0.0], x]))
    n = np.minimum(np.arange(1, x.size + 1), k)
    return (c[1:] - c[np.arange(1, x.size + 1) - n]) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", metavar="LABEL=FOLDER")
    ap.add_argument("--tags", nargs="+", required=True)
    ap.add_argument("--last", type=int, default=0, help="each run's last N steps, renumbered from 0 (0: all steps as logged)")
    ap.add_argument("--smooth", type=int, default=1, help="trailing mean over K steps")
    ap.add_argument("--out", required=True, help="PNG file")
    args = ap.parse_args()
    runs = []
    for text in args.runs:
        label, sep, folder = text.partition("=")
        if not sep or not label or not folder:
            ap.error(f"expected LABEL=FOLDER, got {text!r}")
        runs.append((label, folder))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(args.tags), 1, figsize=(7, 2.6 * len(args.tags)), sharex=True, squeeze=False)
    for ax, tag in zip(axes[:, 0], args.tags):
        for label, folder in runs:
            steps, values = read_scalars(folder, tag)
            if args.last > 0:
                first = steps.max() - args.last + 1  # by step, not by point: a tag may skip steps
                keep = steps >= first
                steps, values = steps[keep] - first, values[keep]
            line, = ax.plot(steps, trailing_mean(values, args.smooth), label=label)
            if args.smooth > 1:
                ax.plot(steps, values, color=line.get_color(), alpha=0.2, linewidth=0.8)
        ax.set_ylabel(tag, fontsize=8)
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("MAPPO iteration" if args.last > 0 else "step")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
