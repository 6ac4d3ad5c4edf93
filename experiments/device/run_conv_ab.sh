#!/bin/bash
# One GPU call (carry [".whl_min"], timeout 600, an H100 for the goal): chunk_policy with the VAE convs
# as cuDNN convs (default, launched from the host between CUDA graphs) and as GEMMs
# (--cfg.model.vae.conv-impl gemm, captured in the graphs), alternating on one machine so drift shows:
# bench_infer's own --run.xla-flag-sets, one process per entry (~90 s each). "gemmx" adds the Motion DiT's
# 17-token attention as plain XLA ops instead of 64 cuDNN custom calls per chunk; "gemmr" the video
# residual stream in bf16 (video.residual_dtype=compute). ENTRIES=4 runs only lax1 gemm1 lax2 gemm2.
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/gpu.txt
G="|--cfg.model.vae.conv-impl gemm"
if [ "${ENTRIES:-6}" = 4 ]; then
  SETS=("lax1=" "gemm1=$G" "lax2=" "gemm2=$G")
else
  SETS=("lax1=" "gemm1=$G" "gemmx1=$G --cfg.model.motion.attention xla"
        "gemmr1=$G --cfg.model.video.residual-dtype compute" "lax2=" "gemm2=$G")
fi
python3 -m experiments.bench_infer --config cosmos2b --run.out $OUT/conv_ab.json --run.iters 30 --run.warmup 5 \
  --run.flag-set-timeout-s 100 --run.xla-flag-sets "${SETS[@]}" 2>&1 | tee $OUT/conv_ab.log | tail -9
