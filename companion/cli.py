"""The `rotorloc` command line: one entry point, subcommands registered by each package.

Each registrar module imports only argparse at module level; the heavy imports happen
inside the command handlers so that `rotorloc --help` stays fast. A user's mistake ends in
one line `rotorloc: error: …` and an exit status from `rotorloc.companion.exit_codes`.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import sys
from importlib import metadata

from rotorloc.companion.exit_codes import CliError, ExitCode

# Modules with a `register(subparsers)` function adding top-level subcommands.
REGISTRARS = [
    "rotorloc.sim.cli",
    "rotorloc.sim.mock_fc.cli",
    "rotorloc.companion.params_cli",
    "rotorloc.companion.companion_cli",
    "rotorloc.companion.install_cli",
    "rotorloc.companion.demo_cli",
    "rotorloc.companion.localize_cli",
    "rotorloc.models.train_cli",
    "rotorloc.models.eval_cli",
]
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


class DefaultsFormatter(argparse.HelpFormatter):
    """Appends "(default: X)" to an option's help unless the help already names its default
    or there is none to name (None, False, an empty list)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        help_ = action.help or ""
        default = action.default
        if (
            "default" in help_
            or default is None
            or default is False
            or default == argparse.SUPPRESS
            or default == []
            or not action.option_strings
        ):
            return help_
        return f"{help_} (default: %(default)s)"


class RotorlocParser(argparse.ArgumentParser):
    """Every (sub)parser shows defaults: `add_subparsers` builds children of this class."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        kwargs.setdefault("formatter_class", DefaultsFormatter)
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]


def version() -> str:
    try:
        return metadata.version("rotorloc")
    except metadata.PackageNotFoundError:  # running from a source tree that is not installed
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = RotorlocParser(
        prog="rotorloc",
        description="Localize a multi-rotor from the sound of its phase-modulated rotors.",
        epilog="Exit status: 0 ok, 1 failed, 2 bad input, 3 estimator cannot load, 4 device or "
        "peer unavailable (rotorloc.companion.exit_codes).",
    )
    parser.add_argument("--version", action="version", version=f"rotorloc {version()}")
    parser.add_argument(
        "--log-level",
        type=str.upper,
        choices=LOG_LEVELS,
        default=None,
        help="log level of the rotorloc loggers (default: WARNING; the companion: its config's log.level)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in REGISTRARS:
        importlib.import_module(name).register(sub)
    return parser


def error_message(exc: BaseException) -> str:
    """One line naming what is wrong (a KeyError's message without its repr quotes)."""
    if isinstance(exc, KeyError) and exc.args:
        text = str(exc.args[0])
    elif isinstance(exc, OSError) and exc.strerror:
        text = exc.strerror if exc.filename is None else f"{exc.filename}: {exc.strerror}"
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


def exit_code_of(exc: BaseException) -> ExitCode | None:
    """The exit status for an error a user can fix (None: a bug, let the traceback show)."""
    if isinstance(exc, CliError):
        return exc.code
    if isinstance(exc, OSError) and exc.errno in (errno.EADDRINUSE, errno.EBUSY, errno.ENODEV):
        return ExitCode.UNAVAILABLE
    if isinstance(exc, ValueError | FileNotFoundError | KeyError | IsADirectoryError | PermissionError):
        return ExitCode.USAGE
    return None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from rotorloc.companion.logs import setup_logging

    setup_logging(args.log_level or "WARNING", as_json=False)
    try:
        result = args.handler(args)
    except KeyboardInterrupt:
        print("rotorloc: interrupted", file=sys.stderr)
        return int(ExitCode.INTERRUPTED)
    except Exception as exc:
        code = exit_code_of(exc)
        if code is None:
            raise
        print(f"rotorloc: error: {error_message(exc)}", file=sys.stderr)
        return int(code)
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
