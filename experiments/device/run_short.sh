#!/bin/bash
# Short GPU call (carry [".whl_min"]): check_attention + bench_infer --run.quick (cosmos2b, no torch reference).
set -x
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl
export PYTHONPATH=/tmp/site
nvidia-smi --query-gpu=name,memory.total --format=csv > $OUT/gpu.txt
timeout 75 python3 -m experiments.check_attention --out $OUT/check_attention.json > $OUT/check_attention.log 2>&1
timeout ${INFER_S:-300} python3 -m experiments.bench_infer --config cosmos2b --run.out $OUT/bench_infer.json --run.iters 20 \
  --run.warmup 3 --run.no-torch-ref --run.quick --run.profile-dir /tmp/prof > $OUT/bench_infer.log 2>&1
tail -40 $OUT/bench_infer.log
