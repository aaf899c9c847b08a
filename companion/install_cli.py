"""`rotorloc install-companion` (systemd) and `rotorloc files` (packaged config, unit, params)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    ic = sub.add_parser(
        "install-companion",
        help="install the companion as a systemd service: user, /etc/rotorloc config, unit",
        description="Create the rotorloc user (groups dialout, audio), /etc/rotorloc/companion.toml "
        "(kept if present) and /etc/systemd/system/rotorloc-companion.service pointing at this "
        "installation. Then: systemctl enable --now rotorloc-companion.",
    )
    ic.add_argument("--root", default="/", help="install into this root directory (an image, a test)")
    ic.add_argument("--executable", default=None, help="the rotorloc script the unit runs (default: this one)")
    ic.add_argument("--link-url", default=None, help="link.url of a new config, e.g. serial:///dev/ttyACM0:921600")
    ic.add_argument("--dry-run", action="store_true", help="print the steps, change nothing")
    ic.set_defaults(handler=_install)

    fl = sub.add_parser("files", help="the example config, the systemd unit, firmware parameters, training configs")
    fs = fl.add_subparsers(dest="files_command", metavar="FILES_COMMAND")
    fs.required = True
    ls = fs.add_parser("list", help="name every packaged file")
    ls.set_defaults(handler=_list)
    cp = fs.add_parser("copy", help="copy a packaged file (or every file of a folder) out of the package")
    cp.add_argument("name", help="a name from `rotorloc files list`, or a folder (firmware_params)")
    cp.add_argument("dest", nargs="?", default=".", help="folder (or file name for one file)")
    cp.add_argument("--force", action="store_true", help="replace existing files")
    cp.set_defaults(handler=_copy)


def _install(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rotorloc.companion.installer import default_executable, install

    exe = Path(args.executable) if args.executable else default_executable()
    install(Path(args.root), exe, args.link_url, args.dry_run, lambda line: print(line, flush=True))
    return 0


def _list(args: argparse.Namespace) -> int:
    from rotorloc.companion.package_files import packaged_files

    for name in packaged_files():
        print(name)
    return 0


def _copy(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rotorloc.companion.package_files import copy

    for path in copy(args.name, Path(args.dest), args.force):
        print(path)
    return 0
