"""The `rotorloc` command line: one entry point, subcommands registered by each package.

Each registrar module imports only argparse at module level; the heavy imports happen
inside the command handlers so that `rotorloc --help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules with a `register(subparsers)` function adding top-level subcommands.
REGISTRARS = [
    "rotorloc.sim.cli",
    "rotorloc.sim.mock_fc.cli",
    "rotorloc.companion.params_cli",
    "rotorloc.companion.companion_cli",
    "rotorloc.companion.demo_cli",
    "rotorloc.companion.localize_cli",
    "rotorloc.models.train_cli",
    "rotorloc.models.eval_cli",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rotorloc",
        description="Localize a multi-rotor from the sound of its phase-modulated rotors.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in REGISTRARS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.handler(args)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        print(f"rotorloc: error: {exc}", file=sys.stderr)
        return 2
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
