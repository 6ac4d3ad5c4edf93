#!/bin/bash
# Copy each bench_train trace point under DIR (default /tmp/trace_train) to $OUT: its Perfetto trace as
# NAME_trace.json.gz and its HLO, for `python -m wam_jax.trace_summary` here.
for d in ${1:-/tmp/trace_train}/*/; do
  [ -d "$d" ] || continue
  n=$(basename $d); T=$(find $d -name perfetto_trace.json.gz | tail -1)
  [ -n "$T" ] && cp "$T" $OUT/${n}_trace.json.gz; cp $d/*.hlo.txt.gz $OUT/ 2>/dev/null
done
