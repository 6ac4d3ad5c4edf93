#!/bin/bash
# One GPU call (carry [".whl_min"], timeout ~560, an H100 for the goals): with the serving loop's
# released results (session 28: held results cost 1.25 ms per chunk in CUDA-graph updates), which of
# these makes the chunk faster, each chunk_policy_grouped in its own process (bench_infer flag sets):
#   serving  the defaults;
#   graphs   XLA command buffers for FUSION..CUDNN with min graph size 1 (session 27 measured them only
#            with held results, where every extra captured command is one more update);
#   vxla     the Video DiT's attention in XLA instead of cuDNN (36 custom calls per chunk, each with a
#            memset, launched between the CUDA graphs; the same switch for the motion head saved 0.3-0.5 ms).
# Then Policy.infer (bench_policy, pinned_out only) with POLICY_FLAGS / POLICY_ARGS (default: none).
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl 2>&1 | grep -v "already exists"
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
if [ "${JAX_CACHE:-/tmp/jax_cache}" != off ]; then export JAX_COMPILATION_CACHE_DIR=${JAX_CACHE:-/tmp/jax_cache}; fi
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/gpu.txt
G="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN;--xla_gpu_graph_min_graph_size=1"
SETS=${SETS:-"serving=|--run.no-tree-chunk graphs=$G|--run.no-tree-chunk vxla=|--run.no-tree-chunk;--cfg.model.video.attention;xla"}
python3 -m experiments.bench_infer --config cosmos2b --run.out $OUT/variants.json --run.iters 40 --run.warmup 5 \
  --run.flag-set-timeout-s ${FLAG_S:-150} --run.xla-flag-sets $SETS 2>&1 | tee $OUT/variants.log | tail -12
[ "${POLICY_S:-150}" -gt 0 ] && XLA_FLAGS="$POLICY_FLAGS" timeout ${POLICY_S:-150} python3 -m experiments.bench_policy \
  --config cosmos2b --run.iters 50 --run.warmup 5 --run.max-batch 1 --run.host-transfers pinned_out \
  --run.out $OUT/bench_policy.json $POLICY_ARGS 2>&1 | tee $OUT/bench_policy.log | tail -14
exit 0
