"""firmware_params/*.params: parsed, applied and verified against the mock over MAVLink."""

from __future__ import annotations

import asyncio
import socket
import sys
from pathlib import Path

import pytest
from _mavlink_harness import mock_and_link, run
from rotorloc.companion.mavlink.params import ParamClient, read_params_file
from rotorloc.sim.mavlink_dialect.params_wire import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32
from rotorloc.sim.mock_fc.server import MockFcConfig, MockFlightController

ROOT = Path(__file__).resolve().parents[1]
PARAM_FILES = sorted((ROOT / "firmware_params").glob("*.params"))
HEIGHT_OVERLAY = ROOT / "firmware_params" / "ekf2_vision_height.params"  # loaded after ekf2_vision.params
PROFILE_FILES = [p for p in PARAM_FILES if p != HEIGHT_OVERLAY]  # one vehicle's set, no name twice


def test_every_shipped_params_file_parses_and_is_documented() -> None:
    assert {p.name for p in PARAM_FILES} >= {
        "ekf2_vision.params",
        "ekf2_vision_height.params",
        "companion_link.params",
        "esc_telemetry.params",
    }
    readme = (ROOT / "firmware_params" / "README.md").read_text()
    for path in PARAM_FILES:
        for e in read_params_file(path):
            assert e.name in readme, f"{e.name} of {path.name} is not explained in the README"
    ekf = {e.name: e for e in read_params_file(ROOT / "firmware_params" / "ekf2_vision.params")}
    assert (ekf["EKF2_EV_CTRL"].value, ekf["EKF2_EV_CTRL"].param_type) == (1, MAV_PARAM_TYPE_INT32)
    assert ekf["EKF2_HGT_REF"].value == 0 and ekf["EKF2_GPS_CTRL"].value == 0
    assert ekf["EKF2_EV_DELAY"].value <= ekf["EKF2_DELAY_MAX"].value
    # the companion never sends what EKF2 would drop as too old, nor refuses what it would fuse
    from rotorloc.companion.config import PublishConfig

    assert PublishConfig().max_estimate_age_s == pytest.approx(ekf["EKF2_DELAY_MAX"].value * 1e-3)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("1\t1\tEKF2_EV_CTRL\t1\n", "expected 5 tab-separated columns"),
        ("1\t1\tEKF2_EV_CTRL\t1.5\t6\n", "is not an integer"),
        ("1\t1\tEKF2_EV_CTRL\t1\t4\n", "PX4 uses 6 .INT32. or 9 .REAL32."),
        ("1\t1\tTHIS_NAME_IS_TOO_LONG\t1\t6\n", "is not a parameter name"),
        ("1\t1\tA\t1\t6\n1\t1\tA\t2\t6\n", "already set on line 1"),
        ("# only a comment\n", "no parameters"),
    ],
)
def test_bad_params_files_name_line_and_problem(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "x.params"
    p.write_text(text)
    with pytest.raises(ValueError, match=match):
        read_params_file(p)


def test_apply_then_verify_against_the_mock_with_px4_integer_encoding() -> None:
    entries = [e for p in PROFILE_FILES for e in read_params_file(p)]

    async def scenario() -> None:
        async with mock_and_link() as (fc, link):
            await link.wait_connected(3.0)
            client = ParamClient(link)
            before = await client.verify(entries)
            assert any(r.status == "mismatch" for r in before)  # PX4 defaults differ
            applied = await client.apply(entries)
            assert all(r.ok for r in applied), [r for r in applied if not r.ok]
            after = await client.verify(entries)
            assert all(r.ok for r in after)
            # Stored as integers on the FC side, not as float bit patterns.
            assert fc.params.value("EKF2_EV_CTRL") == 1 and isinstance(fc.params.value("EKF2_EV_CTRL"), int)
            assert fc.params.value("SER_TEL2_BAUD") == 921600
            assert fc.params.value("EKF2_EVP_NOISE") == pytest.approx(0.05)
            # A value the FC refuses is reported, not hidden.
            assert await client.set("EKF2_EV_CTRL", 99, MAV_PARAM_TYPE_INT32) == (
                1,
                MAV_PARAM_TYPE_INT32,
            )
            assert await client.read("NO_SUCH_PARAM") is None
            assert (await client.read("EKF2_EV_DELAY")) == (0.0, MAV_PARAM_TYPE_REAL32)

    run(scenario(), 30)


def test_the_height_overlay_turns_on_vision_height_and_nothing_else() -> None:
    """A 3-D localizer's z: EKF2_EV_CTRL bits 0 + 1 (PX4 params_external_vision.yaml) and the
    vision height reference (EKF2_HGT_REF 3, module.yaml); the barometer stays fused."""
    base = {e.name: e for e in read_params_file(ROOT / "firmware_params" / "ekf2_vision.params")}
    over = {e.name: e for e in read_params_file(HEIGHT_OVERLAY)}
    assert {n: (e.value, e.param_type) for n, e in over.items()} == {
        "EKF2_EV_CTRL": (0b11, MAV_PARAM_TYPE_INT32),
        "EKF2_HGT_REF": (3, MAV_PARAM_TYPE_INT32),
    }
    assert base["EKF2_EV_CTRL"].value & 1 and not base["EKF2_EV_CTRL"].value & 2  # 2-D: horizontal only
    assert base["EKF2_BARO_CTRL"].value == 1 and "EKF2_BARO_CTRL" not in over

    async def scenario() -> None:
        async with mock_and_link() as (fc, link):
            await link.wait_connected(3.0)
            client = ParamClient(link)
            assert all(r.ok for r in await client.apply(list(base.values())))
            assert all(r.ok for r in await client.apply(list(over.values())))
            assert all(r.ok for r in await client.verify(list(over.values())))
            after = await client.verify(list(base.values()))  # the 2-D profile now differs in exactly two
            assert sorted(r.name for r in after if not r.ok) == ["EKF2_EV_CTRL", "EKF2_HGT_REF"]
            assert fc.params.value("EKF2_EV_CTRL") == 3 and fc.params.value("EKF2_BARO_CTRL") == 1

    run(scenario(), 30)


def test_rotorloc_params_cli_apply_and_verify() -> None:
    path = ROOT / "firmware_params" / "companion_link.params"

    async def cli(fc_port: int, mode: str) -> tuple[int, str]:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "rotorloc.companion.cli",
            "params",
            mode,
            str(path),
            "--url",
            f"udpout://127.0.0.1:{fc_port}",
            "--timeout",
            "5",
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT,
            cwd=ROOT,
        )
        out, _ = await asyncio.wait_for(proc.communicate(), 60)
        return proc.returncode or 0, out.decode()

    async def scenario() -> None:
        async with MockFlightController(MockFcConfig()) as fc:
            rc, out = await cli(fc.port, "verify")
            assert rc == 1 and "mismatch MAV_1_CONFIG" in out
            rc, out = await cli(fc.port, "apply")
            assert rc == 0 and "apply: 5/5 parameters" in out, out
            rc, out = await cli(fc.port, "verify")
            assert rc == 0 and "verify: 5/5" in out, out

    run(scenario(), 90)


def test_param_set_addressed_to_another_system_is_ignored() -> None:
    async def scenario() -> None:
        async with mock_and_link() as (fc, link):
            await link.wait_connected(3.0)
            from rotorloc.sim.mavlink_dialect.params_wire import encode_param_value

            wire = encode_param_value(1, MAV_PARAM_TYPE_INT32)
            link.send(link.mav.param_set_encode(5, 1, b"EKF2_EV_CTRL", wire, MAV_PARAM_TYPE_INT32))
            await asyncio.sleep(0.3)
            assert fc.params.value("EKF2_EV_CTRL") == 0 and fc.stats.wrong_target == 1
            link.send(link.mav.param_set_encode(1, 1, b"EKF2_EV_CTRL", wire, MAV_PARAM_TYPE_INT32))
            await asyncio.sleep(0.3)
            assert fc.params.value("EKF2_EV_CTRL") == 1

    run(scenario(), 15)


def test_params_cli_without_a_flight_controller_fails_clearly(tmp_path: Path) -> None:
    import subprocess

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        silent_port = s.getsockname()[1]
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "rotorloc.companion.cli",
                "params",
                "verify",
                str(ROOT / "firmware_params" / "esc_telemetry.params"),
                "--url",
                f"udpout://127.0.0.1:{silent_port}",
                "--timeout",
                "1",
            ],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=60,
        )
    assert r.returncode == 4  # ExitCode.UNAVAILABLE: nobody answered (systemd would retry)
    assert "no HEARTBEAT from flight controller 1/1" in r.stderr
