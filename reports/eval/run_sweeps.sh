#!/usr/bin/env bash
# SNR sweep (efficiency vs the bound, 10–60 dB) and the room-mismatch sweep. Repository root.
set -euo pipefail
R=.venv/bin/rotorloc
$R eval table --estimators ml --modulations slow_sine --snr 10,40,60 --positions 2 --azimuths 8 \
  --out reports/eval --name snr_sweep
$R eval table --estimators ml --modulations slow_sine --snr 25 --positions 2 --azimuths 4 \
  --scenes gamma-0.95,aspect-2.0,scaled-0.5 --model-scene reference --out reports/eval --name mismatch
# the rows of the reference table the first run (run_all.sh) did not reach before the deadline
$R eval table --estimators ml --modulations gradual_frequency,offset_quadrature,offset --snr 25,inf \
  --positions 2 --azimuths 4 --out reports/eval --name reference_rest
