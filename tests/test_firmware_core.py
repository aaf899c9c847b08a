"""The firmware core (firmware/, C99): its own C unit tests, and the same code through
ctypes against the Python contract as the oracle (sim.limits.check_plan, the plan's
closed forms, plan_wire's checksum), plus a fuzz of the parameters and the plan fields."""

from __future__ import annotations

import math
import shutil
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rotorloc.sim.limits import PhysicalLimits, check_plan
from rotorloc.sim.mavlink_dialect.plan_wire import PlanChunk, plan_checksum, reason_for_limit_code
from rotorloc.sim.mock_fc.firmware import FirmwareCore, param_table
from rotorloc.sim.mock_fc.module import limit_params
from rotorloc.sim.modulation import phase, phase_rate
from rotorloc.sim.phase_plan import PhasePlan
from rotorloc.sim.presets import gradual_frequency

ROOT = Path(__file__).resolve().parents[1]
LIMITS = PhysicalLimits()
OWNER = (1, 191)


def _core() -> FirmwareCore:
    core = FirmwareCore(LIMITS.spin)
    for name, value in limit_params(LIMITS).items():
        assert core.set_param(name, value, 0) == "OK"
    return core


def test_the_c_unit_tests_pass(tmp_path: Path) -> None:
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc, "no C compiler on PATH (.ci/run installs gcc)"
    ext = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["ext-modules"][0]
    sources = [str(ROOT / s) for s in ext["sources"]]
    exe = tmp_path / "test_rlc_core"
    flags = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2"]
    includes = [f"-I{ROOT / d}" for d in ext["include-dirs"]]
    tests = [str(p) for p in sorted((ROOT / "firmware" / "tests").glob("*.c"))]
    build = subprocess.run(
        [cc, *flags, *includes, *sources, *tests, "-lm", "-o", str(exe)], capture_output=True, text=True
    )
    assert build.returncode == 0, build.stderr
    out = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "ok: 0 failed checks" in out.stdout, out.stdout


# What the core may call: libm, and the C library's string formatting (no heap, no OS).
PORTABLE_CALLS = {
    "fabs", "fabsf", "fmax", "fmaxf", "fmin", "fminf", "fmod", "fmodf", "floor", "floorf", "ceil", "ceilf", "llround",
    "sqrt", "sqrtf", "sin", "sinf", "cos", "cosf", "sincos", "sincosf", "snprintf", "strncmp", "memcpy",
    "memset",
}  # fmt: skip


def test_the_core_has_no_heap_no_os_calls_and_no_state_outside_rlc_core_t(tmp_path: Path) -> None:
    """No heap, no OS calls, fixed-size state. Compiled without optimisation (so
    nothing writable is folded away) and without PIC (so a const table lands in .rodata), the
    core may hold no writable global (.data/.bss: state outside rlc_core_t, RAM on the FC)
    and call nothing beyond PORTABLE_CALLS."""
    cc, nm = shutil.which("cc") or shutil.which("gcc"), shutil.which("nm")
    assert cc and nm, "needs cc and nm (binutils; .ci/run installs gcc)"
    ext = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["ext-modules"][0]
    includes = [f"-I{ROOT / d}" for d in ext["include-dirs"]]
    objects = []
    for src in ext["sources"]:
        obj = tmp_path / (Path(src).stem + ".o")
        cmd = [cc, "-std=c99", "-O0", "-fno-pic", *includes, "-c", str(ROOT / src), "-o", str(obj)]
        subprocess.run(cmd, check=True)
        objects.append(str(obj))
    defined, undefined = set(), set()
    writable = []
    for line in subprocess.run([nm, *objects], capture_output=True, text=True, check=True).stdout.splitlines():
        fields = line.split()
        if len(fields) == 2 and fields[0] == "U":
            undefined.add(fields[1])
        elif len(fields) == 3:
            defined.add(fields[2])
            if fields[1] in "dDbBcC":
                writable.append(fields[2])
    assert not writable, f"writable globals (state outside rlc_core_t): {writable}"
    external = undefined - defined
    assert external <= PORTABLE_CALLS, f"calls beyond libm/snprintf: {sorted(external - PORTABLE_CALLS)}"


def test_parameter_defaults_are_the_python_limits() -> None:
    table = {p.name: p for p in param_table()}
    for name, value in limit_params(LIMITS).items():
        assert table[name].default == pytest.approx(value, rel=1e-7), name
    assert all(len(name) <= 16 for name in table)
    assert (table["RLC_EN"].param_type, table["RLC_WDOG_TMO"].param_type) == (6, 9)


def test_checksum_is_plan_wires() -> None:
    plan = gradual_frequency()
    core = _core()
    assert core.checksum(plan.beta, plan.offset_rad, plan.period_s) == plan_checksum(
        plan.beta, plan.offset_rad, plan.period_s
    )


def _random_plan(rng: np.random.Generator) -> PhasePlan:
    k = int(rng.integers(1, 17))
    depth = 10 ** rng.uniform(-1.5, 1.8)  # from far inside to far outside the limits
    beta = rng.normal(0, 1, (4, k)) * depth / k * rng.uniform(0, 1, (4, 1))
    period = float(10 ** rng.uniform(-1.6, 0.5))
    return PhasePlan(beta.astype(np.float32).astype(np.float64), period_s=float(np.float32(period)))


def test_core_check_agrees_with_the_python_oracle_on_random_plans() -> None:
    rng = np.random.default_rng(15)
    core = _core()
    verdicts = {"NONE": 0}
    for _ in range(400):
        plan = _random_plan(rng)
        reason, rotor, value, limit = core.check_plan(plan.beta, plan.offset_rad, plan.period_s)
        oracle = check_plan(plan, LIMITS)
        if not oracle:
            assert reason == "NONE", (reason, value, limit)
            verdicts["NONE"] += 1
            continue
        first = oracle[0]
        if abs(first.value - first.limit) < 1e-5 * abs(first.limit):
            continue  # on the boundary: float32 limits may differ in the last bit
        assert reason == reason_for_limit_code(first.code), (reason, first)
        assert rotor == (255 if first.rotor is None else first.rotor)
        assert value == pytest.approx(first.value, rel=1e-6) and limit == pytest.approx(first.limit, rel=1e-6)
        verdicts[reason] = verdicts.get(reason, 0) + 1
    assert verdicts["NONE"] >= 40 and len(verdicts) >= 5, verdicts  # both sides were exercised


def test_core_flies_the_plans_closed_form() -> None:
    plan = gradual_frequency()
    core = _core()
    for r in range(4):
        assert core.on_chunk(
            PlanChunk(3, r, 4, plan.n_harmonics, plan.period_s, plan.beta[r], plan.offset_rad[r]), OWNER
        ).result in ("IN_PROGRESS", "ACCEPTED")
    ack = core.on_activate(3, plan_checksum(plan.beta, plan.offset_rad, plan.period_s), 0, OWNER, 1_000_000)
    assert ack.result == "ACCEPTED", ack
    t_us = ack.time_usec + np.arange(0, 2_000_000, 997)
    dw, psi = core.run(t_us)
    tau = torch.from_numpy((t_us - ack.time_usec) * 1e-6)
    beta = torch.from_numpy(plan.beta)
    hover = plan.hover_rate_rad_s(LIMITS.shaft_rate_rad_s) - LIMITS.shaft_rate_rad_s
    expected_dw = hover[:, None] + phase_rate(beta, tau, plan.period_s).numpy()
    expected_psi = plan.offset_rad[:, None] + hover[:, None] * tau.numpy() + phase(beta, tau, plan.period_s).numpy()
    np.testing.assert_allclose(dw.T, expected_dw, atol=1e-4)  # float32: 1.6e-5 of the 6.4 rad/s peak
    wrapped = np.remainder(psi.T - expected_psi + math.pi, 2 * math.pi) - math.pi
    assert np.max(np.abs(wrapped)) < 1e-4


FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.sampled_from([0.0, -0.0, 1e-45, 3.4e38, -3.4e38]),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from([p.name for p in param_table()]), value=FLOATS, running=st.booleans())
def test_fuzzed_parameters_keep_every_value_valid(name: str, value: float, running: bool) -> None:
    core = _core()
    if running:
        plan = gradual_frequency()
        for r in range(4):
            core.on_chunk(PlanChunk(2, r, 4, plan.n_harmonics, plan.period_s, plan.beta[r], plan.offset_rad[r]), OWNER)
        assert (
            core.on_activate(2, plan_checksum(plan.beta, plan.offset_rad, plan.period_s), 0, OWNER, 0).result
            == "ACCEPTED"
        )
    info = {p.name: p for p in param_table()}[name]
    before = core.param(name)
    result = core.set_param(name, value, 1000)
    after = core.param(name)
    assert math.isfinite(after) and info.minimum <= after <= info.maximum
    if result == "OK":
        assert after == np.float32(value)
    else:
        assert after == before
    if result == "WEAKENS":
        assert running
    if running and core.plan_id:  # still flying: the plan still passes every limit
        plan = gradual_frequency()
        assert core.check_plan(plan.beta, plan.offset_rad, plan.period_s)[0] == "NONE"


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    plan_id=st.integers(0, 0xFFFF),
    rotor=st.integers(0, 255),
    n_rotors=st.integers(0, 255),
    k=st.integers(0, 255),
    period=FLOATS,
    beta=st.lists(FLOATS, min_size=16, max_size=16),
    offset=FLOATS,
    checksum=st.integers(0, 2**32 - 1),
    start=st.one_of(st.just(0), st.integers(0, 2**64 - 1)),
)
def test_fuzzed_plan_fields_never_fly_an_unchecked_plan(
    plan_id, rotor, n_rotors, k, period, beta, offset, checksum, start
) -> None:
    core = _core()
    beta = np.array(beta, dtype=np.float64)
    for r in range(4) if n_rotors == 4 and rotor < 4 else [rotor]:
        ack = core.on_chunk(PlanChunk(plan_id, r, n_rotors, k, period, beta, offset), OWNER)
        assert ack.result in ("ACCEPTED", "IN_PROGRESS", "REJECTED") and len(ack.text) <= 50
    stored = plan_checksum(np.tile(beta[: max(k, 1)], (4, 1)), np.full(4, offset), period) if 1 <= k <= 16 else 0
    for crc in (checksum, stored):
        ack = core.on_activate(plan_id, crc, start, OWNER, 10_000_000)
        if ack.result == "ACCEPTED":
            flown = np.tile(beta[:k], (4, 1))
            assert core.check_plan(flown, np.full(4, offset), period)[0] == "NONE"
            dw, _ = core.run(np.arange(10_000_000, 12_000_000, 1000, dtype=np.uint64))
            assert np.all(np.isfinite(dw))
            assert np.max(np.abs(np.diff(dw, axis=0))) <= LIMITS.max_accel_rad_s2 * 1e-3 * (1 + 1e-5)


def test_angle_tracker_latches_an_encoder_and_integrates_erpm_with_a_drifting_constant() -> None:
    from rotorloc.sim.mock_fc.firmware import AngleTracker

    omega = LIMITS.shaft_rate_rad_s
    cpr = 4096
    enc = AngleTracker(AngleTracker.ENCODER, cpr)
    for t_us in range(0, 20_001, 1000):  # counts latched at 1 kHz with their timestamps
        enc.latch_count(t_us, int(omega * t_us * 1e-6 / (2 * math.pi) * cpr))
    angle, valid = enc.at(20_500, max_age_us=5000)
    true = math.remainder(omega * 20_500e-6, 2 * math.pi) % (2 * math.pi)
    assert valid and abs(angle - true) < 2 * 2 * math.pi / cpr  # within two counts
    assert enc.rate_rad_s == pytest.approx(omega, rel=2e-2)
    assert not enc.at(40_000, max_age_us=5000)[1]  # stale: the valid bit clears
    # eRPM only (7 pole pairs): a 0.1 % rpm error integrates into a growing angle error.
    erpm = omega / (2 * math.pi) * 60 * 7 * 1.001
    integ = AngleTracker(AngleTracker.ERPM)
    errors = []
    for t_us in range(0, 10_000_001, 1000):
        integ.latch_erpm(t_us, erpm, 7)
        if t_us % 1_000_000 == 0:
            got = integ.at(t_us, 5000)[0]
            errors.append(abs(math.remainder(got - omega * t_us * 1e-6, 2 * math.pi)))
    assert errors[1] == pytest.approx(omega * 1e-3 * 1.0, rel=0.05)  # 0.147 rad after 1 s
    assert errors[-1] > 5 * errors[1] * 0.9  # it keeps growing: the constant drifts
