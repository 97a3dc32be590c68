"""The `gpn-hil` command line: `gpn-hil --help` lists the subcommands.

The top layer: it may import every other one, and nothing imports it.
"""

from gpn_hil.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
