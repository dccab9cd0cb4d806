"""A uniform model soup: the mean of the team weights of several checkpoints fine-tuned from one clone
(:func:`average_policies`), written to ``--out`` for ``hmars eval``::

    .venv/bin/python experiments/soup.py runs/a/checkpoints/ckpt_1216000.pt runs/b/checkpoints/ckpt_1216000.pt \
        --out runs/soup/ab.pt
    hmars eval runs/a/checkpoints/ckpt_1216000.pt runs/soup/ab.pt --config experiments/configs/validation.yaml \
        --episodes 50 --repeats 4 --planners learned

All checkpoints must hold the same team spec. Averaging runs that did not start from one set of
weights gives a team of no use: their networks' units are not aligned.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def average_policies(paths: list[str | Path]) -> dict[str, Any]:
    """The payload of the first checkpoint of ``paths`` with every floating-point tensor of the team
    replaced by its mean over all of them: a uniform "model soup" (Wortsman et al., 2022) of runs
    fine-tuned from one clone, whose weights lie in one basin. The counters record the parts."""
    import torch

    from hmars_rl.errors import CheckpointError
    from hmars_rl.policies.checkpoint import load_checkpoint

    if len(paths) < 2:
        raise CheckpointError(f"average_policies: needs at least two checkpoints, got {len(paths)}")
    first, *rest = [load_checkpoint(p) for p in paths]
    for path, other in zip(paths[1:], rest):
        if other["spec"] != first["spec"]:
            raise CheckpointError(f"{paths[0]} and {path} hold different team specs: {first['spec']} and {other['spec']}")
        if other["policy"].keys() != first["policy"].keys():
            raise CheckpointError(f"{paths[0]} and {path} hold different networks")
    state = {}
    for k, v in first["policy"].items():
        stack = [v] + [o["policy"][k] for o in rest]
        state[k] = torch.stack(stack).double().mean(0).to(v.dtype) if v.is_floating_point() else v
    counters = dict(first["counters"], averaged_from=[str(p) for p in paths])
    return {**{k: v for k, v in first.items() if k not in ("versions", "trainer")}, "policy": state, "counters": counters}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    from hmars_rl.errors import CheckpointError
    from hmars_rl.policies.checkpoint import save_checkpoint

    try:
        payload = average_policies(args.checkpoints)
    except CheckpointError as err:
        sys.exit(f"soup: error: {err}")
    print(f"wrote {save_checkpoint(args.out, payload)}: the mean of {len(args.checkpoints)} teams")


if __name__ == "__main__":
    main()
