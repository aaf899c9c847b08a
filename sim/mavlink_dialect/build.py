"""Build the project dialect with pymavlink's mavgen at run time, cached by content hash.

The generated Python module goes to a per-user cache directory
(`sim.cache.cache_root`), under
`mavlink/<sha256 of inputs>/`, never into site-packages. The key covers the project XML,
pymavlink's common.xml and pymavlink's version, so any change rebuilds.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import re
import shutil
import sys
import tempfile
import threading
import xml.etree.ElementTree as ET
from pathlib import Path
from types import ModuleType

from rotorloc.sim.cache import cache_root

# MAVLink 2 must be chosen before pymavlink.mavutil is imported anywhere (message ids > 255).
os.environ.setdefault("MAVLINK20", "1")

DIALECT_XML = Path(__file__).with_name("rotorloc.xml")
"""The project dialect shipped as package data."""

_UPSTREAM_COPIES = {290: "ESC_INFO", 291: "ESC_STATUS"}
_lock = threading.Lock()
_loaded: dict[str, ModuleType] = {}


class DialectError(ValueError):
    """The dialect XML cannot be turned into a MAVLink module; the message says why."""


def _common_xml() -> Path:
    import pymavlink

    return Path(pymavlink.__file__).parent / "dialects" / "v20" / "common.xml"


def check_dialect_xml(path: Path) -> ET.Element:
    """Parse the dialect XML and return its root, or raise DialectError naming the defect."""
    try:
        text = path.read_bytes()
    except FileNotFoundError as exc:
        raise DialectError(f"dialect XML {path} does not exist") from exc
    if not text.strip():
        raise DialectError(f"dialect XML {path} is empty")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        line, col = exc.position
        hint = " (the file looks truncated)" if "no element found" in str(exc) or ("unclosed token" in str(exc)) else ""
        raise DialectError(f"dialect XML {path} is not well-formed at line {line}, column {col}: {exc}{hint}") from exc
    if root.tag != "mavlink":
        raise DialectError(f"dialect XML {path}: root element is <{root.tag}>, expected <mavlink>")
    if root.find("messages") is None:
        raise DialectError(f"dialect XML {path} has no <messages> section")
    return root


def _dialect_name(path: Path) -> str:
    stem = re.sub(r"\W", "_", path.stem)
    return stem if stem and not stem[0].isdigit() else f"d_{stem}"


def _wrapped_xml(root: ET.Element, common: Path) -> bytes:
    """The project XML plus `<include>` of pymavlink's common.xml (absolute path).

    Messages copied from upstream (ESC_INFO, ESC_STATUS) are dropped when the installed
    common.xml already has them, so a newer pymavlink does not fail on duplicates.
    """
    common_text = common.read_text(encoding="utf-8")
    root = ET.fromstring(ET.tostring(root))
    messages = root.find("messages")
    assert messages is not None  # checked in check_dialect_xml
    for msg in list(messages):
        mid = int(msg.get("id", "-1"))
        if mid in _UPSTREAM_COPIES and f'id="{mid}"' in common_text:
            messages.remove(msg)
    for old in root.findall("include"):
        root.remove(old)
    include = ET.Element("include")
    include.text = str(common)
    root.insert(0, include)
    return b'<?xml version="1.0"?>\n' + ET.tostring(root)


def _input_hash(xml_bytes: bytes, common: Path) -> str:
    import pymavlink

    h = hashlib.sha256()
    for part in (xml_bytes, common.read_bytes(), str(pymavlink.__version__).encode(), b"py3-2.0"):
        h.update(hashlib.sha256(part).digest())
    return h.hexdigest()


def _generate(wrapper: Path, out_py: Path) -> None:
    from pymavlink.generator import mavgen

    opts = mavgen.Opts(
        str(out_py.with_suffix("")),
        wire_protocol="2.0",
        language="Python3",
        validate=True,
        strict_units=False,
    )
    log = io.StringIO()
    try:
        with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            ok = mavgen.mavgen(opts, [str(wrapper)])
    except SystemExit as exc:  # mavgen calls exit(1) on schema errors
        detail = exc.code if isinstance(exc.code, str) else log.getvalue().strip()
        raise DialectError(f"mavgen rejected dialect {wrapper.name}: {detail}") from exc
    except Exception as exc:
        raise DialectError(f"mavgen failed on dialect {wrapper.name}: {exc}\n{log.getvalue()}") from exc
    if ok is False or not out_py.exists():
        raise DialectError(f"mavgen produced no module for {wrapper.name}:\n{log.getvalue().strip()}")


def build_dialect(xml_path: Path = DIALECT_XML, cache_dir: Path | None = None) -> Path:
    """Generate (or find in the cache) the Python module for `xml_path`; return its path."""
    xml_path = Path(xml_path)
    root = check_dialect_xml(xml_path)
    common = _common_xml()
    name = _dialect_name(xml_path)
    wrapped = _wrapped_xml(root, common)
    digest = _input_hash(wrapped, common)
    target = (cache_dir or cache_root()) / "mavlink" / digest
    out_py = target / f"{name}.py"
    if out_py.exists():
        return out_py
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp_dir = Path(tempfile.mkdtemp(dir=target.parent, prefix=".build-"))
    try:
        wrapper = tmp_dir / f"{name}.xml"
        wrapper.write_bytes(wrapped)
        _generate(wrapper, tmp_dir / f"{name}.py")
        try:
            os.replace(tmp_dir, target)  # atomic publish of the whole directory
        except OSError:
            if not out_py.exists():  # a concurrent builder won the race: its files are equal
                raise
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    return out_py


def load_dialect(xml_path: Path = DIALECT_XML, cache_dir: Path | None = None, install: bool = True) -> ModuleType:
    """Build (cached) and import the dialect; with `install`, make pymavlink.mavutil use it.

    With `install=True` this sets `mavutil.mavlink` and `mavutil.current_dialect`, which
    `mavutil.mavlink_connection()` reads when it creates the link's MAVLink parser.
    """
    with _lock:
        out_py = build_dialect(xml_path, cache_dir)
        key = str(out_py)
        module = _loaded.get(key)
        if module is None:
            mod_name = f"rotorloc_dialect_{out_py.parent.name[:16]}_{out_py.stem}"
            spec = importlib.util.spec_from_file_location(mod_name, out_py)
            if spec is None or spec.loader is None:
                raise DialectError(f"cannot import generated dialect {out_py}")
            module = importlib.util.module_from_spec(spec)
            sys.modules[mod_name] = module
            spec.loader.exec_module(module)
            _loaded[key] = module
        if install:
            from pymavlink import mavutil

            mavutil.mavlink = module
            mavutil.current_dialect = out_py.stem
        return module


def discard_partial_frame(mav: object) -> bool:
    """Drop a half-received frame left in a pymavlink parser; True if there was one.

    Over UDP a MAVLink frame never spans datagrams, so bytes left after a datagram are a
    truncated or corrupted frame; keeping them would make the parser swallow the start of
    the next datagram.
    """
    if mav.buf_len() == 0:  # type: ignore[attr-defined]
        return False
    mav.buf = bytearray()  # type: ignore[attr-defined]
    mav.buf_index = 0  # type: ignore[attr-defined]
    mav.expected_length = sys.modules[type(mav).__module__].HEADER_LEN_V1 + 2  # type: ignore[attr-defined]
    return True
