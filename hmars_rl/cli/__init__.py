"""The ``hmars`` command line: one module per verb; nothing in the library imports it."""

from hmars_rl.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
