#!/bin/bash
# One GPU call (carry [".whl_min"], timeout 590): this tree's full-size stage-2 step at each SWEEP point
# (default dots:16 dots_inputs:16, one initialised state) with a trace each: the printed scope breakdown
# shows the VAE's conv_layout time (38.5 ms per step before the 2D-conv change) and what "dots_inputs"
# saves over "dots". VAE_REPS=N (carry ".old" too) first times the frozen VAE encode in .old and here.
set -x
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/gpu.txt
V="from wam_jax import configs; from wam_jax.train import bench; import json; print('VAE', json.dumps(bench.bench_vae_encode(configs.get_config('cosmos2b'), ${VAE_BATCH:-20}, steps=5)))"
for i in $(seq ${VAE_REPS:-0}); do
  (cd .old && timeout 90 python3 -c "$V" 2>&1 | grep VAE | sed 's/^/old /')
  timeout 90 python3 -c "$V" 2>&1 | grep VAE | sed 's/^/new /'
done | tee $OUT/vae_ab.txt
timeout ${TRAIN_S:-540} python3 -m experiments.bench_train --run.out $OUT/bench_train.json --run.sweep ${SWEEP:-dots:16 dots_inputs:16} \
  --run.steps 3 --run.warmup 1 --run.no-profile-vae --run.trace-dir /tmp/trace_train > $OUT/bench_train.log 2>&1
tail -70 $OUT/bench_train.log
bash experiments/device/copy_traces.sh /tmp/trace_train
