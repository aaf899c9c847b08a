"""World content encodes its host time; the companion's PortAudio stamps against it (ms). python jack_alignment.py PERIOD SECONDS."""
# ruff: noqa  (one-off measurement probes, kept as run; benchmarks/RESULTS.md quotes them)
"""World content = its host time (mod 100 s); the companion's ring stamps vs content."""
import json, os, subprocess, sys, time, textwrap
import numpy as np
ROOT = str(__import__("pathlib").Path(__file__).resolve().parents[2])
sys.path.insert(0, ROOT)
from rotorloc.sim.demo.jack_audio import JackWorldAudio
period = int(sys.argv[1]); dur = float(sys.argv[2])
def render(host, n):
    t = (host % 100.0) + np.arange(n) / 48000
    return np.repeat(t[:, None], 8, 1).astype(np.float32)
jack = JackWorldAudio(render, 8, period_frames=period)
jack.start()
from _reader import portaudio_reader
READER = portaudio_reader(ROOT, period, 20, f"""
out = []
while time.monotonic() - t0 < {dur}:
    time.sleep(1.0)
    f = ring.end_frame - 48000
    got = ring.read(f, 1)
    st = ring.time_of_frame(f)
    if got is not None and st is not None:
        out.append((round(time.monotonic()-t0,1), float(got[0][0,0]) - (st % 100.0)))
src.stop()
print(json.dumps(dict(gaps=ring.stats.gaps, err_ms=[(t, round(1e3*e, 3)) for t, e in out])))
""")
p = subprocess.run([sys.executable, "-c", READER], capture_output=True, text=True, env=os.environ)
print(p.stdout.strip()[-1500:])
print("world underruns", jack.underruns, "xruns", jack.xruns)
jack.stop()
