"""``hmars maps fetch NAME...``: download Moving AI maps with a SHA-256 check (:mod:`hmars_rl.world.fetch`)."""

from __future__ import annotations

import argparse

from hmars_rl.cli.common import add_common, check_outputs, write_json
from hmars_rl.errors import ConfigError
from hmars_rl.world.fetch import MAP_BASE_URL, fetch_map


def run(args: argparse.Namespace) -> int:
    """Fetch every named map in turn; the first failure stops with its one-line error."""
    check_outputs(args, files=("json",), folders=("dest",))
    if args.sha256 and len(args.names) != 1:
        raise ConfigError(f"--sha256: checks one map, got {len(args.names)} names")
    results = []
    for name in args.names:
        r = fetch_map(name, args.dest, base_url=args.base_url, sha256=args.sha256, verify=not args.no_verify,
                      overwrite=args.overwrite)
        print(f"{r['status']:<8} {r['path']}  sha256 {r['sha256'][:16]}...  {r['bytes']} bytes")
        results.append(r)
    write_json(args.json, {"maps": results})
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("maps", help="Moving AI maps: fetch NAME... downloads them with a SHA-256 check")
    p.add_argument("action", choices=["fetch"], help="fetch: download the named maps")
    p.add_argument("names", nargs="+", metavar="NAME", help="Moving AI map names, e.g. Boston_0_1024 Paris_1_1024")
    p.add_argument("--dest", default=None, help="folder to keep them in (default: $HMARS_MAPS_DIR, else ./maps)")
    p.add_argument("--base-url", default=MAP_BASE_URL, help=f"where NAME.map.zip lies (default {MAP_BASE_URL})")
    p.add_argument("--sha256", default=None, metavar="HEX", help="the expected digest of a map without a known one")
    p.add_argument("--no-verify", action="store_true", help="keep a map whose digest is not known (never a wrong one)")
    p.add_argument("--overwrite", action="store_true", help="replace a file of that name already there")
    add_common(p)
    p.set_defaults(func=run)
