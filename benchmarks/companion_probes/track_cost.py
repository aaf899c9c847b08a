"""Physics estimator: full search vs refinement from a nearby start (ms, error)."""
# ruff: noqa  (one-off measurement probes, kept as run; benchmarks/RESULTS.md quotes them)
import time, math, sys
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
import torch
torch.set_num_threads(1)
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import synthesize
from rotorloc.sim.presets import preset
from rotorloc.sim.phase_loop import realize_phase
from rotorloc.models.physics.ml_estimator import MaximumLikelihoodLocalizer, FitStatus
sc = Scene(); est = MaximumLikelihoodLocalizer(sc)
plan = preset("slow_sine")
ph = realize_phase(plan.phase_samples(1024).double(), math.inf, plan.period_s).float()[None]
st = sc.tensors(torch.float32)
g = torch.Generator().manual_seed(0)
full, trk, errs = [], [], []
for k in range(6):
    xy = torch.tensor([[1.6 + 0.3 * k, 2.2 + 0.2 * k, 0.4 * k]])
    sig = synthesize(st, xy, ph[0]) if False else synthesize(st, xy, ph)
    sig = sig + 0.01 * sig.std() * torch.randn(sig.shape, generator=g)
    az = xy[:, 2]
    t0 = time.perf_counter(); e = est.estimate(sig, ph, az); t1 = time.perf_counter()
    start = (xy[:, :2] + 0.03).reshape(1, 1, 2).double()
    with torch.no_grad(): r = est.fit(sig, ph, az, initial_m=start)
    t2 = time.perf_counter()
    full.append(t1 - t0); trk.append(t2 - t1)
    errs.append((float((e.position_m - xy[:, :2]).norm()), float((r.position_m - xy[:, :2]).norm()), int(r.status[0])))
print("full ms", [round(1e3 * x) for x in full]); print("track ms", [round(1e3 * x) for x in trk]); print("err full/track m, status", errs)
