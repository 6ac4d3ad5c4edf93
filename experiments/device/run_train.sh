#!/bin/bash
# One GPU call (carry [".whl_min"], timeout 600): the full-size stage-2 step at each SWEEP point
# (REMAT:BATCH[:RESIDUAL], default below: dots and dots_inputs at the card's largest batch) on one initialised state, with a trace of two steps per point
# (busiest ops, idle gaps and the scope breakdown in the JSON; traces and HLO copied to $OUT).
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
# default sweep: "dots" against "dots_inputs" (also keeps the three bf16 modulated norms per block, so the
# backward does not recompute the norm + modulation chain) at one batch. Estimated peaks (session 19, H200:
# 60.7 GiB at dots 16 = 29 GiB of state + ~2 GiB per sample; dots_inputs ~2.3 GiB per sample): batch 32 on a
# 141 GB H200 (~93 / ~103 GiB), batch 16 on an H100 (dots_inputs 20 would be ~75 GiB, too close to its cap)
# The third point adds XLA's dynamic-slice fusion (per-point compile option): session 19's trace had 15.5 ms
# per step of memcpy128 in the scans' command buffers (16 or 11 activation-sized copies per block), the
# slices of the stacked saved activations that the GEMM custom calls cannot read in place.
# The init draws its params with unsafe_rbg (bench_train's default: the init compiles ~3x faster).
MIB=$(nvidia-smi --query-gpu=memory.total --format=csv,noheader,nounits | head -1)
if [ "${MIB:-0}" -gt 100000 ]; then BIG=32; else BIG=16; fi
DSF=xla_gpu_enable_dynamic_slice_fusion=true
# TRACE=0 skips the traces (~20 s per point) when the device budget is short
if [ "${TRACE:-1}" = 0 ]; then TRACE_ARGS=""; else TRACE_ARGS="--run.trace-dir /tmp/trace_train"; fi
timeout ${TRAIN_S:-570} python3 -m experiments.bench_train --run.out $OUT/bench_train.json --run.sweep ${SWEEP:-dots:$BIG dots_inputs:$BIG dots_inputs:$BIG@$DSF} \
  --run.steps ${STEPS:-5} --run.warmup 1 --run.no-profile-vae $TRACE_ARGS > $OUT/bench_train.log 2>&1
tail -60 $OUT/bench_train.log
# each point's Perfetto trace and HLO come back for `python -m wam_jax.trace_summary` here
for d in /tmp/trace_train/*/; do
  [ -d "$d" ] || continue
  n=$(basename $d); T=$(find $d -name perfetto_trace.json.gz | tail -1)
  [ -n "$T" ] && cp "$T" $OUT/${n}_trace.json.gz; cp $d/*.hlo.txt.gz $OUT/ 2>/dev/null
done
ls -la $OUT
