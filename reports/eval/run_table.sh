#!/bin/sh
# Issue 5's one table and the robustness sweeps of the best two estimators, regenerable:
#     sh reports/eval/run_table.sh            (≈ 30–40 min on the shared 2-core VM, one thread, before session 4's faster ML)
# `own` = the shipped neural checkpoint's learned plan (models/data/neural_small_posthoc); every
# estimator runs on the same windows there (the neural's rotor constants when it was trained so).
set -e
export OMP_NUM_THREADS=1
EVAL=".venv/bin/rotorloc eval table"
MODS=own,constant,slow_sine,fast_sine,gradual_frequency,offset,offset_quadrature
# 1. every estimator × every modulation × {noiseless, 25 dB}, single and aggregated, bound alongside
$EVAL --estimators ml,mmse,neural,demod-net --modulations $MODS --snr inf,25 \
    --positions 12 --azimuths 16 --out reports/eval --name table
# 2. robustness, ml and neural on the neural's plan: rooms unlike the reference (ml assumes the
#    reference; its refits from more starts and across the wall ridges are off: they only cost
#    time when the model is wrong, every window being refused)
$EVAL --estimators ml,neural --modulations own --snr inf --model-scene reference \
    --option ml.retry_starts=3 --option "ml.wall_restart_m=()" \
    --scenes scaled-0.5,scaled-2.0,aspect-0.5,aspect-2.0,sheared-22.5,sheared-45.0,gamma-0.05,gamma-0.95 \
    --positions 6 --azimuths 8 --out reports/eval --name robustness_rooms
# 3. robustness to sensor noise (mmse: the posterior mean, for the low SNRs)
$EVAL --estimators ml,mmse,neural --modulations own --snr 5,15,25,35 \
    --positions 8 --azimuths 8 --out reports/eval --name robustness_snr
# 4. the same sweeps for demod-net (the most accurate learned estimator) on its own modulation
$EVAL --estimators demod-net --modulations offset_quadrature --snr 5,15,25,35 \
    --positions 8 --azimuths 8 --out reports/eval --name robustness_snr_demod
$EVAL --estimators demod-net --modulations offset_quadrature --snr inf --no-bound \
    --scenes scaled-0.5,scaled-2.0,aspect-0.5,aspect-2.0,sheared-22.5,sheared-45.0,gamma-0.05,gamma-0.95 \
    --positions 6 --azimuths 8 --out reports/eval --name robustness_rooms_demod
