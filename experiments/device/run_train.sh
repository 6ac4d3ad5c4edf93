#!/bin/bash
# One GPU call (carry [".whl_min"], timeout 590): the full-size stage-2 step (remat dots) at two batches on
# one initialised state, with a trace of two steps per point (busiest ops and idle gaps in the JSON).
set -x
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/gpu.txt
# Preflight (seconds): the cuDNN attention VJP at the Motion DiT's odd length, so a failure costs no init.
python3 -c "
import jax, jax.numpy as jnp
from wam_jax.nn.attention import attention
q = jnp.ones((2, 17, 4, 64), jnp.bfloat16)
g = jax.grad(lambda q: attention(q, q, q, 'cudnn').astype(jnp.float32).sum())(q)
print('preflight cudnn grad ok', g.shape, g.dtype)" || exit 1
timeout ${TRAIN_S:-560} python3 -m experiments.bench_train --run.out $OUT/bench_train.json --run.sweep ${SWEEP:-dots:16 dots:20} \
  --run.steps 3 --run.warmup 1 --run.no-profile-vae --run.trace-dir /tmp/trace_train > $OUT/bench_train.log 2>&1
tail -60 $OUT/bench_train.log
bash experiments/device/copy_traces.sh /tmp/trace_train
ls -la $OUT
