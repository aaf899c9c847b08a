#!/usr/bin/env bash
# The issue-5 tables (small: 2 CPU cores shared). Run from the repository root.
set -euo pipefail
R=.venv/bin/rotorloc
$R eval table --estimators ml --modulations constant,slow_sine,fast_sine,gradual_frequency,offset,offset_quadrature \
  --snr inf,25 --positions 3 --azimuths 8 --out reports/eval --name reference
$R eval table --estimators ml --modulations slow_sine --snr 10,40,60 --positions 3 --azimuths 8 \
  --out reports/eval --name snr_sweep
$R eval table --estimators ml --modulations slow_sine --snr 25 --positions 2 --azimuths 4 \
  --scenes gamma-0.05,gamma-0.95,sheared-22.5,aspect-2.0,scaled-0.5 --model-scene reference \
  --out reports/eval --name mismatch
