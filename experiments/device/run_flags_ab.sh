#!/bin/bash
# One GPU call (carry [".whl_min", ".old"], timeout ~540): chunk_policy under XLA command-buffer flag sets on
# one machine (default, +CONVOLUTION, the same explicit list without it, +CONVOLUTION again), then, in what
# is left of BUDGET_S, the frozen VAE encode of a stage-2 batch in .old and in this tree.
T0=$(date +%s)
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/gpu.txt
A="python3 -m experiments.bench_infer --config cosmos2b --run.policy-chunk-only --run.no-policy --run.no-torch-ref --run.iters 30 --run.warmup 5"
LIST=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN
run() {  # name, XLA_FLAGS
  XLA_FLAGS="$2" timeout 100 $A --run.out $OUT/$1.json > $OUT/$1.log 2>&1
  echo "$1 [$2] $(grep 'chunk_policy ' $OUT/$1.log | tail -1) t=$(( $(date +%s) - T0 ))s" | tee -a $OUT/flags_ab.txt
}
run default1 ""
run conv1 "--xla_gpu_enable_command_buffer=$LIST,CONVOLUTION"
run list1 "--xla_gpu_enable_command_buffer=$LIST"
run conv2 "--xla_gpu_enable_command_buffer=$LIST,CONVOLUTION"
V="from wam_jax import configs; from wam_jax.train import bench; import json; print('VAE', json.dumps(bench.bench_vae_encode(configs.get_config('cosmos2b'), ${VAE_BATCH:-16}, steps=5)))"
if [ $(( ${BUDGET_S:-520} - ($(date +%s) - T0) )) -gt 100 ]; then
  (cd .old && timeout 60 python3 -c "$V" 2>&1 | grep VAE | sed 's/^/old /') | tee -a $OUT/vae_ab.txt
fi
if [ $(( ${BUDGET_S:-520} - ($(date +%s) - T0) )) -gt 50 ]; then
  timeout 60 python3 -c "$V" 2>&1 | grep VAE | sed 's/^/new /' | tee -a $OUT/vae_ab.txt
fi
