"""GPU readiness without a GPU: every tensor of the forward model and the localizers is made on the
device of its inputs.

The inputs live on the CPU while the default device is `meta`: a tensor made without
`device=` lands on `meta`, and the first operation that mixes it with the CPU data raises
("Tensor on device meta is not on the expected device cpu") — the error a CUDA run would meet
with a stray CPU tensor. The results must also equal the plain run's (nothing was computed on
`meta`).
"""

from __future__ import annotations

import pytest
import torch
from rotorloc.models.estimators import build_estimator
from rotorloc.sim.presets import preset
from rotorloc.sim.room import Room
from rotorloc.sim.scene import Scene
from rotorloc.sim.synthesis import synthesize

SCENE = Scene()
# the middle of the room and a pose 2 cm from a wall's keep-out, where a mirrored microphone
# comes close enough to a rotor for the exact sum (`sim.radiation_table.ring_sum`)
POSES = torch.tensor([[2.5, 2.5, 0.3], [0.95, 1.0, 1.0]], dtype=torch.float64)


def _phases(name: str, batch: int = 2) -> torch.Tensor:
    return preset(name).phase_samples(SCENE.period_samples).expand(batch, -1, -1)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("tabulated", [True, False])
def test_the_fast_path_makes_its_tensors_on_the_inputs_device(dtype, tabulated):
    st = SCENE.tensors(dtype, tabulated=tabulated)
    ph = _phases("slow_sine")
    plain = synthesize(st, POSES, ph)  # builds the scene's caches (tables, direct path) first
    with torch.device("meta"):
        got = synthesize(st, POSES, ph)
        nominal = synthesize(st, POSES, None)
    assert got.device.type == "cpu" and nominal.device.type == "cpu"
    torch.testing.assert_close(got, plain, rtol=0, atol=0)


def test_a_room_with_partly_visible_images_takes_the_source_sum_on_the_inputs_device():
    scene = Scene(room=Room.sheared(22.5))
    st = scene.tensors(torch.float64)
    poses = torch.tensor([[2.5, 2.5, 0.3]], dtype=torch.float64)
    ph = preset("slow_sine").phase_samples(scene.period_samples)
    plain = synthesize(st, poses, ph)
    with torch.device("meta"):
        got = synthesize(st, poses, ph)
    torch.testing.assert_close(got, plain, rtol=0, atol=0)


@pytest.mark.parametrize(
    "name",
    [
        "neural",
        "demod-net",
        "ml",
        "mmse",
    ],
)
def test_a_localizer_makes_its_tensors_on_the_inputs_device(name):
    est = build_estimator(name, SCENE)
    if name == "neural":
        ph = est.commanded_phases(SCENE.period_samples)[None]
    else:
        ph = _phases("offset_quadrature" if name == "demod-net" else "slow_sine", batch=1)
    signals = synthesize(SCENE.tensors(torch.float64), POSES[:1], ph)
    if name == "neural":
        signals = signals.float()
    plain = est.estimate(signals, ph, POSES[:1, 2])
    with torch.device("meta"):
        got = est.estimate(signals, ph, POSES[:1, 2])
    assert got.position_m.device.type == "cpu"
    torch.testing.assert_close(got.position_m, plain.position_m)
