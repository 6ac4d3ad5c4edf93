#!/bin/bash
# One GPU call (built by experiments/device/build_carry.sh; carry [".whl_min", ".simx"], timeout 590):
# check_attention + bench_infer --run.quick, then bench_mjx (MJX-JAX) in what is left of BUDGET_S.
set -x
T0=$(date +%s)
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl
export PYTHONPATH=/tmp/site
nvidia-smi --query-gpu=name,memory.total --format=csv > $OUT/gpu.txt
timeout 75 python3 -m experiments.check_attention --out $OUT/check_attention.json > $OUT/check_attention.log 2>&1
timeout ${INFER_S:-300} python3 -m experiments.bench_infer --config cosmos2b --run.out $OUT/bench_infer.json --run.iters 20 \
  --run.warmup 3 --run.no-torch-ref --run.quick --run.profile-dir /tmp/prof > $OUT/bench_infer.log 2>&1
tail -30 $OUT/bench_infer.log
L=$(( ${BUDGET_S:-560} - ($(date +%s) - T0) ))
echo "left $L s"
if [ $L -gt 120 ]; then
  mkdir -p /tmp/dev && tar xJf .simx/sim.tar.xz -C /tmp/dev
  PYTHONPATH=/tmp/dev/site:/tmp/site WAM_G1_ASSETS=/tmp/dev/g1 timeout $((L - 10)) python3 -m experiments.bench_mjx \
    --envs 4096,16384 --physics jax --renderers jax --steps 64 --cpu-ticks 50 --deadline-s $((L - 60)) \
    --out $OUT/bench_mjx > $OUT/bench_mjx.log 2>&1
  tail -30 $OUT/bench_mjx.log
fi
