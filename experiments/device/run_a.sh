#!/bin/bash
# One GPU call (built by experiments/device/build_carry.sh; carry [".whl_min", ".simx"], timeout 590):
# run_short.sh (check_attention + bench_infer --run.quick), then bench_mjx (MJX-JAX) in what is left of BUDGET_S.
T0=$(date +%s)
bash experiments/device/run_short.sh
set -x
L=$(( ${BUDGET_S:-560} - ($(date +%s) - T0) ))
echo "left $L s"
if [ $L -gt 120 ]; then
  mkdir -p /tmp/dev && tar xJf .simx/sim.tar.xz -C /tmp/dev
  PYTHONPATH=/tmp/dev/site:/tmp/site WAM_G1_ASSETS=/tmp/dev/g1 timeout $((L - 10)) python3 -m experiments.bench_mjx \
    --envs 4096,16384 --physics jax --renderers jax --steps 64 --cpu-ticks 50 --deadline-s $((L - 60)) \
    --out $OUT/bench_mjx > $OUT/bench_mjx.log 2>&1
  tail -30 $OUT/bench_mjx.log
fi
