"""``python -m halo_addon <command>``: trace one direction, bake a table, render a sky.

Each command lives in its own module exposing ``add_parser(subparsers)``; the parser sets
``func`` to the function that runs it and returns the exit status.
"""

from __future__ import annotations

import argparse
import importlib
import sys

EXIT_OK = 0
#: Runtime failure that is not the input's fault (e.g. a method's module not installed).
EXIT_FAILURE = 1
#: Bad input: an option's value or the scene file.
EXIT_BAD_INPUT = 2


class InputError(Exception):
    """Bad input named by its message; sub-commands turn it into one line and EXIT_BAD_INPUT."""


#: Modules that contribute sub-commands, imported in this order.
COMMAND_MODULES = ("cli_trace", "cli_render")


def build_parser():
    parser = argparse.ArgumentParser(prog="python -m halo_addon", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"{__package__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__package__}.{name}":
                raise
            continue
        module.add_parser(sub)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
