"""Play one episode against ``hmars serve`` with simulated humans, as a study simulator would.

    hmars serve &                                       # ws://127.0.0.1:8765
    python examples/service_client.py --url ws://127.0.0.1:8765 --map Boston_0_256

``--local`` starts a service in this process instead (on a free port, logs in a temporary
folder) and stops it at the end. Each tick: read each human's guidance message, move the human
(:class:`hmars_rl.service.client.GuidedHuman`: follows the shown path with ``--compliance``),
send the humans' new cells, get the drones' moves and the next guidance back.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import tempfile

import numpy as np

from hmars_rl.experiment import load_config
from hmars_rl.service.client import GuidedHuman, ServiceClient, play_episode, summary_without_replies
from hmars_rl.service.server import Service, ServiceConfig, ServiceThread


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="ws://127.0.0.1:8765", help="the service (ignored with --local)")
    ap.add_argument("--local", action="store_true", help="start a service in this process")
    ap.add_argument("--token", default=None, help="the service's shared secret, if it has one")
    ap.add_argument("--map", default="Boston_0_256")
    ap.add_argument("--planner", default="hmars", choices=["hmars", "mars", "greedy"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=100, help="max_steps of the session")
    ap.add_argument("--compliance", type=float, default=0.9)
    ap.add_argument("--modality", default="both", help="human_0's stream (human_1 gets prescriptive)")
    args = ap.parse_args()

    open_msg = {"type": "open", "map": {"name": args.map}, "team": {"drones": 2, "humans": 2},
                "planner": args.planner, "seed": args.seed, "max_steps": args.steps,
                "streams": [{"human": "human_0", "modality": args.modality, "heatmap": 4},
                            {"human": "human_1", "modality": "prescriptive"}]}
    humans = {f"human_{i}": GuidedHuman(args.compliance, seed=args.seed * 2 + i) for i in range(2)}
    with contextlib.ExitStack() as stack:
        url = args.url
        if args.local:
            exp = load_config()
            logs = stack.enter_context(tempfile.TemporaryDirectory())
            port = stack.enter_context(ServiceThread(Service(ServiceConfig(port=0, log_dir=logs), exp.env, exp.guidance)))
            url = f"ws://127.0.0.1:{port}"
        client = stack.enter_context(ServiceClient(url, token=args.token))
        result = play_episode(client, open_msg, humans)
    rt = np.asarray(result["round_trip_s"]) * 1000
    print(json.dumps(summary_without_replies(result), indent=1))
    print(f"round trip per tick: p50 {np.percentile(rt, 50):.1f} ms, p95 {np.percentile(rt, 95):.1f} ms "
          f"over {len(rt)} ticks")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
