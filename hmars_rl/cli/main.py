"""The ``hmars`` command: ``hmars <verb> --help`` for each verb, one module per verb.

A user's mistake (bad map, bad config value) prints one ``hmars: error: ...`` line and exits
with code 2; results go to stdout and, with ``--json PATH``, to a machine-readable file.
"""

from __future__ import annotations

import argparse
import sys
from typing import Optional, Sequence

from hmars_rl.cli import (
    bench,
    demo,
    eval,
    export,
    guide,
    maps,
    replicate,
    run,
    serve,
    study,
    train,
    world,
)
from hmars_rl.cli.common import Parser
from hmars_rl.errors import HmarsError

VERBS = (world, maps, demo, run, bench, train, eval, export, guide, study, replicate, serve)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="hmars", description="H-MARS: hierarchical multi-agent search teams")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    for verb in VERBS:
        verb.add_parser(sub)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return int(args.func(args) or 0)
    except HmarsError as exc:
        print(f"hmars: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # Ctrl-C, or a training run's SIGINT / SIGTERM before its first checkpoint
        print(f"hmars: interrupted{f': {exc}' if str(exc) else ''}", file=sys.stderr)
        return getattr(exc, "exit_code", 130)
