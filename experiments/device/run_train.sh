#!/bin/bash
# One GPU call (carry [".whl_min"], timeout 600): the full-size stage-2 step at each SWEEP point
# (REMAT:BATCH[:MODEL][@XLA_OPTION=VALUE], default below) on one initialised state, with a trace of two steps per point
# (busiest ops, idle gaps and the scope breakdown in the JSON; traces and HLO copied to $OUT).
set -x
rm -rf /tmp/trace_train  # a warm machine keeps the last call's traces (the autotune cache may stay)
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
# default sweep: the measured best, then one batch larger. Session 24 (H200): dots+attn+lnstats at batch
# 56 ran 1707.4 / 1703.7 ms per step in two processes, 45.5 % MFU (session 23's H200: 1733.7 ms, 44.8 %).
# Session 24 also measured and dropped a hand-written VJP block loop (uninitialised saved-activation
# buffers instead of scan's zero-filled ones: 1800.1 ms at 56, slower) and legacy cuBLAS with dynamic-slice
# fusion (no change at batch 20 on an H100); session 23: fused projections slower, dynamic-slice fusion
# alone no change. Batch 60 (~1.4 GiB per sample: near 122 GiB of 128.6) has not run: it goes last, as an
# out-of-memory point may take the donated state with it.
# Each point is ~140-190 s of compile with a cold autotune cache; a later one reuses part of it.
# Peaks (H200): dots+attn+lnstats 32 84.0 GiB, 48 105.4 GiB, 56 116.0-116.4 GiB;
# on an H100 (~73 GiB usable) batch 20 peaks at 67.9 GiB.
MIB=$(nvidia-smi --query-gpu=memory.total --format=csv,noheader,nounits | head -1)
if [ "${MIB:-0}" -gt 100000 ]; then HUGE=56; MORE=60; else HUGE=20; MORE=22; fi
# TRACE=0 skips the traces (~20 s per point) when the device budget is short
if [ "${TRACE:-1}" = 0 ]; then TRACE_ARGS=""; else TRACE_ARGS="--run.trace-dir /tmp/trace_train"; fi
# The points share XLA's per-fusion autotune cache (/tmp/xla_autotune), so the second and later compiles
# reuse the GEMM and fusion autotuning of the first (same kernels at the same batch).
# INIT_ON=device draws the params on the GPU (the training loop's way: 154-247 s of an H200 at full size);
# the default "host" draws them with the CPU backend and copies them over
timeout ${TRAIN_S:-570} python3 -m experiments.bench_train --run.out $OUT/bench_train.json --run.sweep ${SWEEP:-dots+attn+lnstats:$HUGE dots+attn+lnstats:$MORE} \
  --run.init-on ${INIT_ON:-host} --run.autotune-cache-dir /tmp/xla_autotune \
  --run.steps ${STEPS:-5} --run.warmup 1 --run.no-profile-vae $TRACE_ARGS > $OUT/bench_train.log 2>&1
tail -60 $OUT/bench_train.log
# each point's Perfetto trace and HLO come back for `python -m wam_jax.trace_summary` here
for d in /tmp/trace_train/*/; do
  [ -d "$d" ] || continue
  n=$(basename $d); T=$(find $d -name perfetto_trace.json.gz | tail -1)
  [ -n "$T" ] && cp "$T" $OUT/${n}_trace.json.gz; cp $d/*.hlo.txt.gz $OUT/ 2>/dev/null
done
ls -la $OUT
