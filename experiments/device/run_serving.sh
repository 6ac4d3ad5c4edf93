#!/bin/bash
# One GPU call (carry [".whl_min"], timeout 600, an H100 for the goals): first chunk_policy alone
# (bench_infer, one process per flag set: "serving" twice, the second from the persistent compile cache;
# the chunk goal's measurement, so it goes first), then Policy.infer and the WebSocket round trip
# (bench_policy) with each Policy.host_transfer mode in alternating rounds ("pinned_out", the default
# since session 24: the result written to pinned host memory by the program; "device": copies around the
# program; "pinned_out+tree": the same with the params tree instead of ParamGroups arrays; add
# "--run.host-transfers pinned_out device pinned_host" for the transfer modes) plus the
# trivial-program transfer variants.
# FLAG_SETS adds XLA flag sets for chunk_policy (NAME=FLAGS[|ARGS], several flags joined by ";"), e.g.
# "cublas=--xla_gpu_enable_triton_gemm=false".
# FLAG_S: seconds per flag set (two compiles, chunk_policy and chunk_policy_grouped, + 2 x 35 calls);
# 100 s ran out on an H200 in session 21 with one compile.
# CHUNK_AGAIN= (empty) runs chunk_policy once instead of twice.
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl 2>&1 | grep -v "already exists"
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
# jax's persistent compilation cache, shared by the processes below (and by XLA's per-fusion autotune
# cache, which jax turns on with it): bench_infer's chunk_policy process can reuse what bench_policy
# compiled and autotuned (session 21: its 100 s went to compiling). Their "compile s" then reads low.
# JAX_CACHE=off compiles every program from scratch.
if [ "${JAX_CACHE:-/tmp/jax_cache}" != off ]; then export JAX_COMPILATION_CACHE_DIR=${JAX_CACHE:-/tmp/jax_cache}; fi
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/gpu.txt
# the host cost per argument array and per kernel of a jitted call (small programs, ~40 s); DISPATCH=0 skips it
[ "${DISPATCH:-1}" = 1 ] && timeout 120 python3 -m experiments.device.check_dispatch $OUT/dispatch.json | tail -18
python3 -m experiments.bench_infer --config cosmos2b --run.out $OUT/flags.json --run.iters 30 --run.warmup 5 \
  --run.flag-set-timeout-s ${FLAG_S:-300} --run.xla-flag-sets "serving=" ${CHUNK_AGAIN-serving_again=} $FLAG_SETS 2>&1 | tee $OUT/flags.log | tail -4
# POLICY_S=0 skips bench_policy (the chunk alone, e.g. when the device budget is short)
[ "${POLICY_S:-300}" -gt 0 ] && timeout ${POLICY_S:-300} python3 -m experiments.bench_policy --config cosmos2b --run.iters 50 --run.warmup 5 \
  --run.max-batch ${MAX_BATCH:-1} --run.out $OUT/bench_policy.json 2>&1 | tee $OUT/bench_policy.log | tail -18
