"""Link building blocks without sockets: clock mapping, rate limit, URLs, signing keys."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rotorloc.companion.mavlink.rate_limit import TokenBucket
from rotorloc.companion.mavlink.timesync import MAX_DRIFT, ClockMapper
from rotorloc.companion.mavlink.urls import parse_url
from rotorloc.sim.mavlink_dialect.params_wire import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    decode_param_value,
    encode_param_value,
)
from rotorloc.sim.mavlink_dialect.signing import read_signing_key


def _exchanges(offset_s: float, drift: float, n: int, seed: int) -> ClockMapper:
    rng = np.random.default_rng(seed)
    cm = ClockMapper(window=n)
    for i in range(n):
        t_send = 0.25 * i
        rtt = 2e-4 + rng.exponential(1e-4)
        t_fc_local = t_send + rng.uniform(0, rtt)  # when the FC stamped, on our clock
        cm.add_exchange(t_send, t_fc_local + offset_s + drift * t_fc_local, t_send + rtt)
    return cm


def test_clock_mapper_recovers_offset_and_drift_within_its_uncertainty() -> None:
    cm = _exchanges(offset_s=-123.456, drift=250e-6, n=64, seed=1)
    est = cm.estimate()
    assert est is not None
    assert abs(est.drift - 250e-6) < 4 * est.drift_sigma
    assert est.drift_sigma < 20e-6
    fc, sigma = cm.local_to_fc(10.0)
    assert abs(fc - (10.0 - 123.456 + 250e-6 * 10.0)) < 4 * sigma
    local, _ = cm.fc_to_local(fc)
    assert local == pytest.approx(10.0, abs=1e-9)


def test_clock_mapper_rejects_queued_round_trips() -> None:
    cm = _exchanges(offset_s=1.0, drift=0.0, n=40, seed=2)
    cm.add_exchange(100.0, 100.0 + 1.0 + 0.4, 100.5)  # a 0.5 s round trip, stamped late
    est = cm.estimate()
    assert est is not None and abs(est.offset_s - 1.0) < 1e-3


def test_clock_mapper_refuses_before_sync_and_bad_samples() -> None:
    cm = ClockMapper()
    with pytest.raises(RuntimeError, match="no TIMESYNC answer"):
        cm.local_to_fc(0.0)
    with pytest.raises(ValueError, match="before it was sent"):
        cm.add_exchange(1.0, 5.0, 0.5)
    cm.add_exchange(0.0, 7.0, 0.001)
    est = cm.estimate()
    assert est is not None and est.drift_sigma == MAX_DRIFT  # one answer: the drift is known only to its bound


def test_token_bucket_limits_rate_and_burst() -> None:
    now = [0.0]
    b = TokenBucket(rate_hz=10.0, burst=3, clock=lambda: now[0])
    assert [b.try_take() for _ in range(4)] == [True, True, True, False]
    now[0] += 0.1
    assert b.try_take() and not b.try_take()
    assert b.wait_time_s() == pytest.approx(0.1)
    with pytest.raises(ValueError, match="> 0"):
        TokenBucket(0.0, 1)


@pytest.mark.parametrize(
    ("url", "kind", "device", "baud"),
    [
        ("udpout://127.0.0.1:14580", "udpout", "udpout:127.0.0.1:14580", None),
        ("udpin://0.0.0.0:14540", "udpin", "udpin:0.0.0.0:14540", None),
        ("serial:///dev/ttyS2:921600", "serial", "/dev/ttyS2", 921600),
        ("/dev/ttyACM0", "serial", "/dev/ttyACM0", None),
    ],
)
def test_urls(url: str, kind: str, device: str, baud: int | None) -> None:
    u = parse_url(url)
    assert (u.kind, u.device, u.baud) == (kind, device, baud)


@pytest.mark.parametrize("url", ["udp://:14540", "tcp://1.2.3.4:5", "udpout://:99", "hello"])
def test_bad_urls_name_the_accepted_forms(url: str) -> None:
    with pytest.raises(ValueError, match="udpin|udpout"):
        parse_url(url)


def test_signing_key_raw_hex_and_wrong(tmp_path: Path) -> None:
    key = bytes(range(32))
    raw, hexf, bad = tmp_path / "raw", tmp_path / "hex", tmp_path / "bad"
    for p, content in ((raw, key), (hexf, (key.hex() + "\n").encode()), (bad, b"short")):
        p.write_bytes(content)
        p.chmod(0o600)
    assert read_signing_key(raw) == key
    assert read_signing_key(hexf) == key
    with pytest.raises(ValueError, match="expected 32 raw bytes or 64 hex"):
        read_signing_key(bad)
    with pytest.raises(FileNotFoundError, match="signing key file not found"):
        read_signing_key(tmp_path / "none")


def test_px4_int32_params_travel_bytewise() -> None:
    wire = encode_param_value(1, MAV_PARAM_TYPE_INT32)
    assert wire == pytest.approx(1.4e-45, rel=0.01)  # what a naive float reader would show
    assert decode_param_value(wire, MAV_PARAM_TYPE_INT32) == 1
    assert decode_param_value(encode_param_value(921600, MAV_PARAM_TYPE_INT32), MAV_PARAM_TYPE_INT32) == 921600
    assert decode_param_value(encode_param_value(-7, MAV_PARAM_TYPE_INT32), MAV_PARAM_TYPE_INT32) == -7
    assert encode_param_value(0.05, MAV_PARAM_TYPE_REAL32) == 0.05
    with pytest.raises(ValueError, match="integer"):
        encode_param_value(1.5, MAV_PARAM_TYPE_INT32)
