"""JACK dummy server + the world renderer + a PortAudio reader process: xruns, underruns, gaps. python jack_probe.py PERIOD SECONDS (env RT=0|1)."""
# ruff: noqa  (one-off measurement probes, kept as run; benchmarks/RESULTS.md quotes them)
import asyncio, json, os, subprocess, sys, time, textwrap
ROOT = str(__import__("pathlib").Path(__file__).resolve().parents[2])
sys.path.insert(0, ROOT)
import numpy as np, torch
torch.set_num_threads(1)
from rotorloc.sim.demo.world import SimWorld, WorldConfig
from rotorloc.sim.demo.jack_audio import JackWorldAudio
period = int(sys.argv[1]); dur = float(sys.argv[2])
from _reader import portaudio_reader
READER = portaudio_reader(ROOT, period, 8, f"""
while time.monotonic() - t0 < {dur}:
    time.sleep(0.5)
src.stop()
print(json.dumps(dict(gaps=ring.stats.gaps, gap_frames=ring.stats.gap_frames, frames=ring.stats.frames, cb=src.callbacks)))
""")
async def main():
    w = SimWorld(WorldConfig(noise_std=0.05))
    async with w:
        jack = JackWorldAudio(w.render_host, 8, period_frames=period, realtime=os.environ.get("RT", "1") == "1")
        xr = []
        jack.start()

        p = await asyncio.create_subprocess_exec(sys.executable, "-c", READER, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL)
        t0 = time.monotonic()
        while p.returncode is None and time.monotonic() - t0 < dur + 10:
            await asyncio.sleep(1.0)
            ft = jack.client.frame_time
            print(f"t={time.monotonic()-t0:5.1f} ft-valid_to={ft - jack._valid_to:8d} underruns={jack.underruns} xruns={jack.xruns} load={open('/proc/loadavg').read().split()[0]}", flush=True)
        out, _ = await p.communicate()
        print(out.decode())
        jack.stop()
asyncio.run(main())
