#!/bin/bash
# One GPU call (carry [".whl_min", ".old"], timeout 420): chunk_policy alone, alternating an older tree and
# this one on the same machine (old, new, old, new), for an A/B that machine-to-machine variance cannot
# spoil. Build the old tree first (ignored folder; add "/.old/" to .git/info/exclude):
#   rm -rf .old && mkdir .old && git archive REV wam_jax experiments | tar x -C .old
set -x
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl_min/*.whl
export PYTHONPATH=/tmp/site PYTHONUNBUFFERED=1
A="python3 -m experiments.bench_infer --config cosmos2b --run.policy-chunk-only --run.no-policy --run.no-torch-ref --run.iters 30 --run.warmup 5"
(cd .old && timeout 120 $A --run.out $OUT/old1.json > $OUT/old1.log 2>&1); grep "chunk_policy " $OUT/old1.log
timeout 120 $A --run.out $OUT/new1.json > $OUT/new1.log 2>&1; grep "chunk_policy " $OUT/new1.log
(cd .old && timeout 110 $A --run.out $OUT/old2.json > $OUT/old2.log 2>&1); grep "chunk_policy " $OUT/old2.log
timeout 100 $A --run.out $OUT/new2.json > $OUT/new2.log 2>&1; grep "chunk_policy " $OUT/new2.log
