"""The simulated flight loop of `rotorloc demo`: world clock, mock FC, microphones."""

ROOM_3D = "room3d-5x5x3"  # sim/data/setups: floor, ceiling, order-2 images, the drone at 1.2 m
PAPER_ROOM = "reference"  # the paper's 2-D room (walls only, first order)
# The demo's world unless told otherwise (torch-free: --help). The paper's room, not ROOM_3D: on
# 2 cores the 3-D full search takes 1–10 s a window inside the loop, and the companion tracks
# (≈ 0.1–0.2 s) only from a healthy published fix, so a 3-D flight publishes nothing until one
# search lands in time (benchmarks/RESULTS.md, "The demo in the 3-D room").
DEMO_ROOM = PAPER_ROOM
