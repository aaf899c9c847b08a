"""The simulated flight loop of `rotorloc demo`: world clock, mock FC, microphones."""

ROOM_3D = "room3d-5x5x3"  # sim/data/setups: floor, ceiling, order-2 images, the drone at 1.2 m
PAPER_ROOM = "reference"  # the paper's 2-D room (walls only, first order): `--room reference`
# The demo's world unless told otherwise (torch-free: --help): the 3-D room. Its full
# search looks around the flight controller's own (barometric, biased) height
# (`localizer.height_prior`), which picks between the floor's and the ceiling's near-twin height
# basins (3.5 cm z RMS on single 20 dB windows at 1.2 m with the prior 0.3 m off, against 28 cm
# without) and cuts the search to 25 poses (benchmarks/RESULTS.md, "The demo in the 3-D room,
# with the height prior"; the flights there).
DEMO_ROOM = ROOM_3D
