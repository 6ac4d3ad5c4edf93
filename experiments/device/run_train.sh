#!/bin/bash
# One GPU call (carry [".whl_min"], timeout 600): the full-size stage-2 step at each SWEEP point
# (REMAT:BATCH[:RESIDUAL][@XLA_OPTION=VALUE], default below) on one initialised state, with a trace of two steps per point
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
# default sweep (session 21 measured dots:32 at 42.8 % MFU and dots_inputs:32 at 42.4 % on an H200):
# 1. every new lever at once: "dots+attn+lnstats" also keeps the cuDNN attention forward's results
#    (session 21's trace ran the attention forward twice per block, 17.8 ms per step of recompute) and
#    the LayerNorms' mean and variance (the backward's norm recompute then has no reductions); "fusedproj"
#    (video.fused_projections) runs q/k/v as one matmul (one GEMM each for the forward, the input
#    gradient and the weight gradient instead of three);
# 2. the same at the larger batch (HUGE: 48 on an H200, ~110 GiB estimated; 20 on an H100), which
#    spreads the per-step fixed costs (AdamW + guard ~39 ms, ~22 ms idle);
# 3. the baseline, for the attribution (last: the goal is absolute, and a point may not fit the call).
# Later: XLA's dynamic-slice fusion as a per-point option, e.g. "dots+attn+lnstats:$BIG:fusedproj@$DSF"
# (36.8 ms per step of memcpy128 in the scans' command buffers: the slices of stacked saved activations
# and weight gradients that the cuBLAS custom calls cannot read or write in place).
# Each point is ~190 s with a cold autotune cache (compile ~156 s): the third may not fit.
# Peaks: dots 16 60.7 GiB, dots 32 80.1 GiB (H200), ~1.2 GiB per sample, +attn ~+7 GiB at 32;
# on an H100 (~73 GiB usable) batch 16.
MIB=$(nvidia-smi --query-gpu=memory.total --format=csv,noheader,nounits | head -1)
if [ "${MIB:-0}" -gt 100000 ]; then BIG=32; HUGE=48; else BIG=16; HUGE=20; fi
DSF=xla_gpu_enable_dynamic_slice_fusion=true
# TRACE=0 skips the traces (~20 s per point) when the device budget is short
if [ "${TRACE:-1}" = 0 ]; then TRACE_ARGS=""; else TRACE_ARGS="--run.trace-dir /tmp/trace_train"; fi
# The points share XLA's per-fusion autotune cache (/tmp/xla_autotune), so the second and later compiles
# reuse the GEMM and fusion autotuning of the first (same kernels at the same batch).
# INIT_ON=device draws the params on the GPU (the training loop's way: 154-247 s of an H200 at full size);
# the default "host" draws them with the CPU backend and copies them over
timeout ${TRAIN_S:-570} python3 -m experiments.bench_train --run.out $OUT/bench_train.json --run.sweep ${SWEEP:-dots+attn+lnstats:$BIG:fusedproj dots+attn+lnstats:$HUGE:fusedproj dots:$BIG} \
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
