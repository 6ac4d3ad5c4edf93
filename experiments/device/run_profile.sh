#!/bin/bash
# One GPU call (carry [".whl_min"], timeout 590): bench_infer --run.quick with a device trace of the
# fastest chunk (its HLO and trace come back under $OUT; `python -m wam_jax.trace_summary TRACE HLO` reads
# them offline), then chunk_policy once per XLA flag set in FLAG_SETS (NAME=FLAGS|CONFIG OVERRIDES, a base
# set first) in what is left of BUDGET_S. Also lists the xla_gpu_* flag names this jaxlib knows
# ($OUT/xla_flags.txt), so later flag sets need not guess.
T0=$(date +%s)
set -x
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache  # the base flag set reuses the profiled compile
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/gpu.txt
python3 -c "import jax, jaxlib; print(jax.__version__, jaxlib.__version__)" >> $OUT/gpu.txt
for so in $(python3 -c "import jaxlib, os, glob; import jax_plugins; print(' '.join(glob.glob(os.path.dirname(jaxlib.__file__)+'/*.so') + glob.glob(os.path.dirname(jax_plugins.__path__[0])+'/jax_plugins/*/*.so')))" 2>/dev/null); do
  strings -n 8 "$so" | grep -oE '^xla_gpu_[a-z0-9_]+$' ; done | sort -u > $OUT/xla_flags.txt
wc -l $OUT/xla_flags.txt
timeout 120 python3 -m experiments.device.check_dispatch $OUT/dispatch.json
timeout ${INFER_S:-300} python3 -m experiments.bench_infer --config cosmos2b --run.out $OUT/bench_infer.json --run.iters 20 \
  --run.warmup 3 --run.no-torch-ref --run.quick --run.profile-dir /tmp/prof > $OUT/bench_infer.log 2>&1
tail -45 $OUT/bench_infer.log
cp /tmp/prof/*.hlo.txt.gz $OUT/ 2>/dev/null
T=$(find /tmp/prof -name perfetto_trace.json.gz | tail -1); [ -n "$T" ] && cp "$T" $OUT/chunk_trace.json.gz
L=$(( ${BUDGET_S:-540} - ($(date +%s) - T0) ))
echo "left $L s"
N=$(echo ${FLAG_SETS:-base=} | wc -w)
if [ $L -gt 150 ]; then
  timeout $((L - 10)) python3 -m experiments.bench_infer --config cosmos2b --run.out $OUT/flags.json --run.iters 30 \
    --run.warmup 5 --run.flag-set-timeout-s $(( (L - 20) / N )) --run.xla-flag-sets ${FLAG_SETS:-base=} \
    > $OUT/flags.log 2>&1
  tail -8 $OUT/flags.log
fi
