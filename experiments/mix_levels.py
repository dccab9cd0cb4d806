"""A team made of two checkpoints' levels: which level (and group) makes one team better than another?

The networks of ``--take`` (a level, optionally of one group) are copied from checkpoint ``DONOR``
into checkpoint ``BASE`` (:func:`mix_levels`); the result is written
to ``--out`` for ``hmars eval``::

    .venv/bin/python experiments/mix_levels.py runs/a/imitation.pt runs/b/imitation.pt --take cell --out runs/mix/a_cells_of_b.pt
    hmars eval runs/a/imitation.pt runs/mix/a_cells_of_b.pt --episodes 50 --repeats 4 --planners learned

Both checkpoints must hold the same team spec (the same observation layout and networks' sizes).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def mix_levels(base: str | Path, donor: str | Path, take: list[str]) -> dict[str, Any]:
    """The payload of checkpoint ``base`` with the networks ``take`` copied from checkpoint ``donor``.

    ``take`` names policy parts of the team (``cell``, ``region``, ``cell_critic``,
    ``region_critic``), each optionally of one group (``cell:drones``). The counters record the mix.
    """
    from hmars_rl.errors import CheckpointError
    from hmars_rl.policies.checkpoint import load_checkpoint

    a, b = load_checkpoint(base), load_checkpoint(donor)
    if a["spec"] != b["spec"]:
        raise CheckpointError(f"{base} and {donor} hold different team specs: {a['spec']} and {b['spec']}")
    groups = list(dict.fromkeys(a["spec"]["agent_groups"]))
    state = dict(a["policy"])
    for item in take:
        part, _, group = item.partition(":")
        if group and group not in groups:
            raise CheckpointError(f"{item}: no group {group!r} in {base} (its groups: {', '.join(groups)})")
        prefixes = tuple(f"groups.{g}.{part}." for g in ([group] if group else groups))
        keys = [k for k in b["policy"] if k.startswith(prefixes)]
        if not keys:
            parts = sorted({k.split(".")[2] for k in b["policy"] if k.startswith("groups.")})
            raise CheckpointError(f"{item}: no such networks in {donor} (its parts: {', '.join(parts)})")
        state.update({k: b["policy"][k] for k in keys})
    counters = dict(a["counters"], mixed_from={"base": str(base), "donor": str(donor), "take": list(take)})
    return {**{k: v for k, v in a.items() if k != "versions"}, "policy": state, "counters": counters}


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
    from hmars_rl.policies.checkpoint import save_checkpoint

    try:
        payload = mix_levels(args.base, args.donor, args.take)
    except CheckpointError as err:
        sys.exit(f"mix_levels: error: {err}")
    print(f"wrote {save_checkpoint(args.out, payload)}: {args.base} with {', '.join(args.take)} from {args.donor}")


if __name__ == "__main__":
    main()
