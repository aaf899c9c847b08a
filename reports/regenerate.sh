#!/bin/sh
# Regenerates every report in reports/ from the repository root:
#     sh reports/regenerate.sh [SECTION …]     SECTION: bound design slam efficiency threshold table fig6
# (no argument: all of them, several hours on 2 CPU cores, one torch thread each). Each report's
# .md starts with the command that wrote it; this file is those commands in order.
set -eu
export OMP_NUM_THREADS=1
R=${R:-.venv/bin/rotorloc}
MODS="constant slow_sine fast_sine gradual_frequency offset offset_quadrature"
SECTIONS=${*:-bound design slam efficiency threshold table fig6}

for section in $SECTIONS; do
case $section in
bound)  # the Cramér–Rao bound maps per modulation (reports/crb)
    $R eval bound-maps --grid 7 --azimuths 4 --snr 25 --out reports/crb ;;
design)  # phases designed for information (reports/design)
    $R eval design --snr 25 --objective mean --steps 12 --grid 3 --azimuths 2 ;;
slam)  # the joint room/position fit (reports/eval/slam.md)
    $R eval slam --truth area_factor=1.15,aspect=1.1,shear_rad=0.0873,gamma=0.7 --windows 8 --snr 30 \
        --modulation slow_sine --seed 0 ;;
efficiency)  # ML against the bound, 10–60 dB, 192 windows; then ML and the posterior mean on 576 others
    for m in $MODS; do
        $R eval efficiency --modulations $m --snr 10,20,30,40,60 --windows 192 --out reports/eval/efficiency/$m
    done
    for e in ml mmse; do
        for m in $MODS; do
            $R eval efficiency --estimator $e --modulations $m --snr 10,20 --windows 576 --seed 1 \
                --out reports/eval/efficiency_576/$e/$m
        done
    done ;;
threshold)  # the threshold region: exhaustive-search ML, minimum-MSE, Ziv–Zakai (needs efficiency)
    $R eval threshold $(for m in slow_sine gradual_frequency constant fast_sine offset offset_quadrature; do
        echo reports/eval/efficiency/$m; done) --out reports/eval/threshold
    $R eval threshold reports/eval/efficiency_576/ml/slow_sine reports/eval/efficiency_576/ml/offset_quadrature \
        --out reports/eval/threshold_576 ;;
table)  # every estimator × every modulation, and the robustness sweeps (reports/eval/table*, robustness*)
    EVAL="$R eval table"
    ALL=own,constant,slow_sine,fast_sine,gradual_frequency,offset,offset_quadrature
    ROOMS=scaled-0.5,scaled-2.0,aspect-0.5,aspect-2.0,sheared-22.5,sheared-45.0,gamma-0.05,gamma-0.95
    # `own` = the shipped neural checkpoint's plan; every estimator runs on the same windows
    $EVAL --estimators ml,mmse,neural,demod-net --modulations $ALL --snr inf,25 \
        --positions 12 --azimuths 16 --out reports/eval --name table
    # rooms unlike the reference, which ml assumes (its refits from more starts are off: they only
    # cost time when the model is wrong, every window being refused)
    $EVAL --estimators ml,neural --modulations own --snr inf --model-scene reference \
        --option ml.retry_starts=3 --option "ml.wall_restart_m=()" \
        --scenes $ROOMS --positions 6 --azimuths 8 --out reports/eval --name robustness_rooms
    $EVAL --estimators ml,mmse,neural --modulations own --snr 5,15,25,35 \
        --positions 8 --azimuths 8 --out reports/eval --name robustness_snr
    # demod-net (the most accurate learned estimator) on its own modulation
    $EVAL --estimators demod-net --modulations offset_quadrature --snr 5,15,25,35 \
        --positions 8 --azimuths 8 --out reports/eval --name robustness_snr_demod
    $EVAL --estimators demod-net --modulations offset_quadrature --snr inf --no-bound \
        --scenes $ROOMS --positions 6 --azimuths 8 --out reports/eval --name robustness_rooms_demod ;;
fig6)  # the neural localizer: learned phases vs the hand-crafted ones (trains into runs/fig6/)
    RL=$R bash reports/neural/fig6.sh ;;
*)
    echo "reports/regenerate.sh: unknown section '$section' (bound design slam efficiency threshold table fig6)" >&2
    exit 2 ;;
esac
done
