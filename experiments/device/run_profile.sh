#!/bin/bash
# One GPU call (carry [".whl_min"], timeout 590): bench_infer --run.quick with a device trace of the
# fastest chunk (its HLO and trace come back under $OUT), then chunk_policy under XLA flag sets (a base
# set first) in what is left of BUDGET_S.
T0=$(date +%s)
set -x
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/gpu.txt
timeout ${INFER_S:-300} python3 -m experiments.bench_infer --config cosmos2b --run.out $OUT/bench_infer.json --run.iters 20 \
  --run.warmup 3 --run.no-torch-ref --run.quick --run.profile-dir /tmp/prof > $OUT/bench_infer.log 2>&1
tail -45 $OUT/bench_infer.log
cp /tmp/prof/*.hlo.txt.gz $OUT/ 2>/dev/null
T=$(find /tmp/prof -name perfetto_trace.json.gz | tail -1); [ -n "$T" ] && cp "$T" $OUT/chunk_trace.json.gz
L=$(( ${BUDGET_S:-540} - ($(date +%s) - T0) ))
echo "left $L s"
if [ $L -gt 150 ]; then
  timeout $((L - 10)) python3 -m experiments.bench_infer --config cosmos2b --run.out $OUT/flags.json --run.iters 20 \
    --run.warmup 3 --run.flag-set-timeout-s $(( (L - 20) / 3 )) --run.xla-flag-sets "base=" \
    'conv_cmdbuf=--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,CONVOLUTION' \
    'conv_legacy=--legacy_command_buffer_custom_call_targets=__cudnn$convBiasActivationForward,__cudnn$convForward' \
    > $OUT/flags.log 2>&1
  tail -8 $OUT/flags.log
fi
