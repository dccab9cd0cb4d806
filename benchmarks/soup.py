"""A uniform model soup: the mean of the team weights of several checkpoints fine-tuned from one clone
(:func:`hmars_rl.trainers.checkpoint.average_policies`), written to ``--out`` for ``hmars eval``::

    .venv/bin/python benchmarks/soup.py runs/a/checkpoints/ckpt_1216000.pt runs/b/checkpoints/ckpt_1216000.pt \
        --out runs/soup/ab.pt
    hmars eval runs/a/checkpoints/ckpt_1216000.pt runs/soup/ab.pt --config benchmarks/configs/validation.yaml \
        --episodes 50 --repeats 4 --planners learned

All checkpoints must hold the same team spec. Averaging runs that did not start from one set of
weights gives a team of no use: their networks' units are not aligned.
"""

from __future__ import annotations

import argparse
import sys


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    from hmars_rl.errors import CheckpointError
    from hmars_rl.policies.checkpoint import average_policies, save_checkpoint

    try:
        payload = average_policies(args.checkpoints)
    except CheckpointError as err:
        sys.exit(f"soup: error: {err}")
    print(f"wrote {save_checkpoint(args.out, payload)}: the mean of {len(args.checkpoints)} teams")


if __name__ == "__main__":
    main()
