"""The simulated flight loop of `rotorloc demo`: world clock, mock FC, microphones."""

DEMO_ROOM = "room3d-5x5x3"  # sim/data/setups: the demo's world unless told otherwise (torch-free: --help)
PAPER_ROOM = "reference"  # the paper's 2-D room (walls only, first order)
