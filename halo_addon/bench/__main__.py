"""``python -m halo_addon.bench <command>`` (see :mod:`halo_addon.bench`)."""

from __future__ import annotations

import argparse
import importlib
import sys

#: Modules that expose ``add_parser(subparsers)`` and set ``func`` (returns an exit status).
COMMAND_MODULES = ("tables", "renderer", "speed_accuracy", "reference_cli", "auto_bench")


def build_parser():
    parser = argparse.ArgumentParser(prog="python -m halo_addon.bench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(f"{__package__}.{name}").add_parser(sub)
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
