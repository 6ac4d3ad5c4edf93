#!/bin/bash
# One GPU call (carry [".whl_min"], timeout ~540, an H100 for the goal): chunk_policy with the VAE convs
# as cuDNN convs (default, launched from the host between CUDA graphs) and as GEMMs
# (--cfg.model.vae.conv-impl gemm, captured in the graphs), alternating on one machine so drift shows.
T0=$(date +%s)
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/gpu.txt
A="python3 -m experiments.bench_infer --config cosmos2b --run.policy-chunk-only --run.no-policy --run.no-torch-ref --run.iters 30 --run.warmup 5"
run() {  # name, extra args
  timeout 100 $A $2 --run.out $OUT/$1.json > $OUT/$1.log 2>&1
  echo "$1 [$2] $(grep 'chunk_policy ' $OUT/$1.log | tail -1) t=$(( $(date +%s) - T0 ))s" | tee -a $OUT/conv_ab.txt
}
for i in 1 2; do
  run lax$i ""
  run gemm$i "--cfg.model.vae.conv-impl gemm"
done
