#!/bin/bash
# One GPU call (carry [".whl_min"], timeout 600, an H100 for the goal): chunk_policy with the config's
# cuDNN kernels (--run.no-serving-kernels: cuDNN VAE convs and Motion-DiT attention, launched from the
# host between XLA's CUDA graphs) against Policy.create's serving kernels (GEMM convs, XLA attention,
# captured in the graphs), alternating on one machine so drift shows: bench_infer's own
# --run.xla-flag-sets, one process per entry (~90 s each). The session-18 table in BENCHMARKS.md came from
# this script's earlier entries (lax / gemm / gemm + XLA motion attention / gemm + bf16 video residual).
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/gpu.txt
C="|--run.no-serving-kernels"
python3 -m experiments.bench_infer --config cosmos2b --run.out $OUT/conv_ab.json --run.iters 30 --run.warmup 5 \
  --run.flag-set-timeout-s 100 --run.xla-flag-sets "cudnn1=$C" "serving1=" "cudnn2=$C" "serving2=" \
  "gemmr1=|--cfg.model.video.residual-dtype compute" 2>&1 | tee $OUT/conv_ab.log | tail -8
