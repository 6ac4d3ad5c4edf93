#!/bin/bash
# One short GPU call (carry [".whl_min"], timeout ~240, an H100 for the goals; ~170 s of command): is the
# chunk's ~1.1 ms gap between bench_infer (10.85 ms in session 27) and Policy.infer's compute part (9.76 ms)
# the previous result kept alive during each call (a new output address, so XLA updates the program's
# CUDA graph command by command)? check_dispatch's kernel rows with "released" (each result freed before
# the next call) beside "same" (held), then chunk_policy_grouped timed both ways in interleaved rounds in
# one process (no params-tree compile: --run.no-tree-chunk). POLICY_S>0 adds bench_policy after it.
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl 2>&1 | grep -v "already exists"
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
if [ "${JAX_CACHE:-/tmp/jax_cache}" != off ]; then export JAX_COMPILATION_CACHE_DIR=${JAX_CACHE:-/tmp/jax_cache}; fi
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/gpu.txt
timeout 45 python3 -m experiments.device.check_dispatch --kernels-only $OUT/dispatch.json | tail -9
timeout ${CHUNK_S:-165} python3 -m experiments.bench_infer --config cosmos2b --run.policy-chunk-only --run.no-policy \
  --run.no-torch-ref --run.no-tree-chunk --run.iters 40 --run.warmup 5 --run.out $OUT/chunk.json 2>&1 \
  | tee $OUT/chunk.log | tail -5
[ "${POLICY_S:-0}" -gt 0 ] && timeout $POLICY_S python3 -m experiments.bench_policy --config cosmos2b --run.iters 50 \
  --run.warmup 5 --run.max-batch 1 --run.out $OUT/bench_policy.json 2>&1 | tee $OUT/bench_policy.log | tail -10
exit 0
