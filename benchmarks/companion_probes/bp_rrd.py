"""A synthetic live-view recording (out/bp.rrd) for looking at the blueprint."""
# ruff: noqa  (one-off measurement probes, kept as run; benchmarks/RESULTS.md quotes them)
import sys, math
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
import numpy as np
from rotorloc.companion.config import ViewConfig
from rotorloc.companion.liveview import LiveView, _WindowTelemetry
from rotorloc.companion.windows import Window
from rotorloc.companion.aggregate import Fix
from rotorloc.companion.telemetry import RotorSample
from rotorloc.sim.scene import Scene
sc = Scene()
v = LiveView.from_config(ViewConfig(mode="save", path="out/bp.rrd"), sc, truth=lambda t: type("P", (), {"x_m": 2.0 + 0.01 * t, "y_m": 3.0})(), world_time=lambda t: t)
rng = np.random.default_rng(0)
om = sc.drone.shaft_rate_rad_s
for n in range(20):
    t = 5 + n * sc.period_s
    sig = np.sin(2 * np.pi * np.arange(1025)[None] / 64 + np.arange(8)[:, None]) + 0.1 * rng.standard_normal((8, 1025))
    ph = 0.3 * np.sin(2 * np.pi * np.arange(1024) / 1024)[None].repeat(4, 0)
    w = Window(t, sig, ph, 0.1 * n, 0.1 * n, t, 0.002)
    pos = np.array([2.0 + 0.01 * t, 3.0]) + 0.02 * rng.standard_normal(2)
    fix = Fix(t, pos, np.diag([4e-4, 9e-4]), min(n + 1, 8), 0.5, 0.02, n >= 2, "" if n >= 2 else "warming up")
    samples = [RotorSample(t + k * 0.02, om * k * 0.02 + ph[:, int(k * 0.02 / sc.period_s * 1024)], np.full(4, om), np.zeros(4), np.zeros(4), 1, 2, 0.0, "dialect") for k in range(17)]
    v.window(w, pos, fix, _WindowTelemetry(samples))
v.close()
print("ok")
