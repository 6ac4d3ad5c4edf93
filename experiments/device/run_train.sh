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
# the vjp block loop (the "vjploop" points) on toy blocks against lax.scan, and whether its buffers compile
# to AllocateBuffer; a failure is reported here and the sweep still runs (its scan point stays valid)
python3 -m experiments.device.check_block_loop 2>&1 | tail -3 | tee $OUT/check_block_loop.txt
# default sweep (session 23 measured dots+attn+lnstats:56 at 44.8 % MFU on an H200, the best so far;
# fused projections were slower, dynamic-slice fusion alone changed nothing):
# 1. "vjploop" (video.block_loop="vjp", wam_jax/models/block_loop.py): the same blocks with a hand-written
#    VJP whose saved activations and per-block gradients live in uninitialised lax.empty buffers. jax's
#    scan zero-fills those stacks first: 38 ms of session 23's 1734 ms step at batch 56 (~45.8 % if all
#    of it goes). It has never run on a GPU: if its compile or run fails, the error is in the JSON and
#    the sweep goes on;
# 2. the same with legacy cuBLAS GEMMs and dynamic-slice fusion ($NOLT). Session 23's trace: the 65 ms of
#    memcpy128 are the forward's copies of each saved matmul output into its stack slice (one per saved
#    GEMM output and block: 32928-row grids, e.g. bf16[32928,8192] in 254 us). The GEMMs are
#    __cublas$lt$matmul calls; dynamic-slice fusion, which lets a GEMM write its slice in place, takes
#    legacy __cublas$gemm calls (the hypothesis this point tests);
# 3. the scan at the same batch, on the same machine (the A/B; it runs only if the call has time left).
# Each point is ~190-250 s with a cold autotune cache; a later one reuses part of it.
# Peaks (H200): dots+attn+lnstats 32 84.0 GiB, 48 105.4 GiB, 56 116.0 GiB (~1.4 GiB per sample);
# on an H100 (~73 GiB usable) batch 16-20.
MIB=$(nvidia-smi --query-gpu=memory.total --format=csv,noheader,nounits | head -1)
if [ "${MIB:-0}" -gt 100000 ]; then HUGE=56; else HUGE=20; fi
NOLT=xla_gpu_enable_cublaslt=false,xla_gpu_enable_dynamic_slice_fusion=true
# TRACE=0 skips the traces (~20 s per point) when the device budget is short
if [ "${TRACE:-1}" = 0 ]; then TRACE_ARGS=""; else TRACE_ARGS="--run.trace-dir /tmp/trace_train"; fi
# The points share XLA's per-fusion autotune cache (/tmp/xla_autotune), so the second and later compiles
# reuse the GEMM and fusion autotuning of the first (same kernels at the same batch).
# INIT_ON=device draws the params on the GPU (the training loop's way: 154-247 s of an H200 at full size);
# the default "host" draws them with the CPU backend and copies them over
timeout ${TRAIN_S:-570} python3 -m experiments.bench_train --run.out $OUT/bench_train.json --run.sweep ${SWEEP:-dots+attn+lnstats:$HUGE:vjploop dots+attn+lnstats:$HUGE:vjploop@$NOLT dots+attn+lnstats:$HUGE} \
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
