#!/bin/bash
# One GPU call (carry [".whl_min"], timeout 590): the full-size stage-2 step (remat dots) at two batches on
# one initialised state, with a trace of two steps per point (busiest ops and idle gaps in the JSON).
set -x
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/gpu.txt
timeout ${TRAIN_S:-560} python3 -m experiments.bench_train --run.out $OUT/bench_train.json --run.sweep ${SWEEP:-dots:16 dots:20} \
  --run.steps 3 --run.warmup 1 --run.no-profile-vae --run.trace-dir /tmp/trace_train > $OUT/bench_train.log 2>&1
tail -60 $OUT/bench_train.log
# The traces and HLO of each point come back for an op-by-op breakdown (kernels -> HLO op_name).
for d in /tmp/trace_train/*/; do
  n=$(basename $d); T=$(find $d -name perfetto_trace.json.gz | tail -1)
  [ -n "$T" ] && cp "$T" $OUT/${n}_trace.json.gz; cp $d/*.hlo.txt.gz $OUT/ 2>/dev/null
done
ls -la $OUT
