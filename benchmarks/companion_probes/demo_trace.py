"""JACK demo with a 2 s trace of the world's JACK stats: python demo_trace.py SECONDS (env LEAD, CHUNK, PERIOD, VIEW, SCRIPT)."""
# ruff: noqa  (one-off measurement probes, kept as run; benchmarks/RESULTS.md quotes them)
import asyncio, sys, time
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[2]))
import numpy as np
import rotorloc.sim.demo.jack_audio as ja, os
ja.LEAD_S = float(os.environ.get("LEAD", ja.LEAD_S)); ja.CHUNK = int(os.environ.get("CHUNK", ja.CHUNK))
from rotorloc.companion.demo import DemoOptions, run_demo
import rotorloc.companion.demo as cd
cd.JACK_PERIOD = int(os.environ.get("PERIOD", cd.JACK_PERIOD))
inst = []
orig = ja.JackWorldAudio.start
def start(self, *a, **k):
    inst.append(self); return orig(self, *a, **k)
ja.JackWorldAudio.start = start
async def trace():
    t0 = time.monotonic()
    while True:
        await asyncio.sleep(2.0)
        if inst:
            j = inst[0]; r = list(j.render_s)[-20:]
            print(f"t={time.monotonic()-t0:5.1f} under={j.underruns} xr={j.xruns} skips={j.skips} lead={(j._valid_to - j.client.frame_time)/48000 if j.client else 0:.2f}s render_ms_med={1e3*np.median(r) if r else 0:.0f} max={1e3*max(r) if r else 0:.0f} load={open('/proc/loadavg').read().split()[0]}", flush=True)
async def main():
    t = asyncio.create_task(trace())
    s = await run_demo(DemoOptions(duration_s=float(sys.argv[1]), view=os.environ.get("VIEW", "none"), rrd="out/trace.rrd", audio="jack", **({"flight_script": os.environ["SCRIPT"]} if os.environ.get("SCRIPT") else {})))
    t.cancel(); print({k: s.get(k) for k in ("estimates_published", "rms_error_xy_m", "rejected", "world_underruns", "windows", "audio_gaps", "jack_xruns")})
asyncio.run(main())
