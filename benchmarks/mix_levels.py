"""A team made of two checkpoints' levels: which level (and group) makes one team better than another?

The networks of ``--take`` (a level, optionally of one group) are copied from checkpoint ``DONOR``
into checkpoint ``BASE`` (:func:`hmars_rl.trainers.checkpoint.mix_levels`); the result is written
to ``--out`` for ``hmars eval``::

    .venv/bin/python benchmarks/mix_levels.py runs/a/imitation.pt runs/b/imitation.pt --take cell --out runs/mix/a_cells_of_b.pt
    hmars eval runs/a/imitation.pt runs/mix/a_cells_of_b.pt --episodes 50 --repeats 4 --planners learned

Both checkpoints must hold the same team spec (the same observation layout and networks' sizes).
"""

from __future__ import annotations

import argparse
import sys


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("base")
    ap.add_argument("donor")
    ap.add_argument("--take", nargs="+", required=True, metavar="PART[:GROUP]",
                    help="what to copy from the donor: cell, region, cell_critic, region_critic, "
                         "optionally of one group (cell:drones)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    from hmars_rl.errors import CheckpointError
    from hmars_rl.policies.checkpoint import mix_levels, save_checkpoint

    try:
        payload = mix_levels(args.base, args.donor, args.take)
    except CheckpointError as err:
        sys.exit(f"mix_levels: error: {err}")
    print(f"wrote {save_checkpoint(args.out, payload)}: {args.base} with {', '.join(args.take)} from {args.donor}")


if __name__ == "__main__":
    main()
