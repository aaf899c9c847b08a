#!/bin/bash
# Paper Fig. 6 for `small`: every row trained for the same 600 steps of 16 windows, seed 0,
# then all compared on the same 24 test positions × 16 azimuths (reports/neural/fig6.*).
#   reports/neural/fig6.sh            # from the repository root; ≈ 5 min a row on 2 CPU cores
# A row whose run in runs/fig6/ already holds its last epoch is not retrained.
set -euo pipefail
RL=${RL:-.venv/bin/rotorloc}
export OMP_NUM_THREADS=1
done_at() { [ -f "runs/fig6/$1/checkpoint.json" ] && grep -q '"epoch": 12,' "runs/fig6/$1/checkpoint.json"; }
row() {  # label config
  if ! done_at "$1"; then
    rm -rf "runs/fig6/$1"
    $RL train --config "$2" --out "runs/fig6/$1" --quiet
  fi
}
row learned configs/train/fig6/small-learned-gradual_frequency.toml
for m in constant slow_sine fast_sine gradual_frequency offset; do
  row "$m" "configs/train/fig6/small-fixed-$m.toml"
done
$RL train-compare --run learned=runs/fig6/learned \
  $(for m in constant slow_sine fast_sine gradual_frequency offset; do echo --run "$m=runs/fig6/$m"; done) \
  --out reports/neural --positions 24 --azimuths 16
