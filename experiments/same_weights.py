"""Are two checkpoints' networks equal bit for bit? For changes meant to leave the numbers as
they were: train the same config with the code before and after, then compare::

    hmars train --config benchmarks/configs/bitcheck.yaml --name bitcheck_after
    git worktree add /tmp/before COMMIT      # the code before; copy bitcheck.yaml there if it predates it
    (cd /tmp/before && PYTHONPATH=/tmp/before /work/main/.venv/bin/python -m hmars_rl.cli train \
        --config benchmarks/configs/bitcheck.yaml --name bitcheck_before)
    python experiments/same_weights.py /tmp/before/runs/bitcheck_before/checkpoints/ckpt_2944.pt \
        runs/bitcheck_after/checkpoints/ckpt_2944.pt

Run the code before from its own folder: ``python -m`` puts the current folder first on
``sys.path``, so from this checkout it would import this checkout's package, whatever
``PYTHONPATH`` says, and compare the code after with itself.

Prints how many of the policy's tensors are equal and the counters of both; exits 1 when any
tensor differs (or the two hold different tensors).
"""

from __future__ import annotations

import argparse
import sys


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("first")
    ap.add_argument("second")
    args = ap.parse_args()

    import torch

    from hmars_rl.policies.checkpoint import load_checkpoint

    a, b = load_checkpoint(args.first), load_checkpoint(args.second)
    pa, pb = a["policy"], b["policy"]
    if set(pa) != set(pb):
        print(f"different tensors: only in the first {sorted(set(pa) - set(pb))}, "
              f"only in the second {sorted(set(pb) - set(pa))}")
        sys.exit(1)
    unequal = [k for k in pa if not torch.equal(pa[k], pb[k])]
    for name, payload in (("first", a), ("second", b)):
        c = payload["counters"]
        print(f"{name}: phase {c['phase']}, iteration {c['iteration']}, frames {c['frames']}")
    shown = ", ".join(unequal[:5]) + (f" and {len(unequal) - 5} more" if len(unequal) > 5 else "")
    print(f"{len(pa) - len(unequal)} of {len(pa)} policy tensors equal" + (f"; unequal: {shown}" if unequal else ""))
    sys.exit(1 if unequal else 0)


if __name__ == "__main__":
    main()
