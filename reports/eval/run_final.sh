#!/usr/bin/env bash
# The issue-5 table and SNR sweep at 4 test positions × 16 azimuths (64 windows a row),
# run when the shared machine was quiet (load ≈ 2). Repository root.
set -euo pipefail
R=.venv/bin/rotorloc
$R eval table --estimators ml --modulations slow_sine,gradual_frequency --snr 10,25,40,60 \
  --positions 4 --azimuths 16 --out reports/eval --name snr_sweep_64
$R eval table --estimators ml --modulations constant,slow_sine,fast_sine,gradual_frequency,offset,offset_quadrature \
  --snr inf,25 --positions 4 --azimuths 16 --out reports/eval --name reference_64
