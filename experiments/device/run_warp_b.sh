#!/bin/bash
# The second of two GPU calls on one warm machine (#7: MJX-Warp on a GPU; one call carries 64 MiB, the
# warp wheel is 149 MB). Call A carried [".whl_min", ".simx", ".wpA"] (the sim packages and G1 assets,
# the first 27 MB of warp.so.xz) and ran anything (e.g. run_serving.sh); this call carries [".wpB"]
# (the rest of warp.so.xz and warp's Python files) within the machine's idle window, so .simx and .wpA are
# still there. Joins warp.so (md5 checked against the wheel's), then bench_mjx with MJX-Warp and MJX-JAX
# physics, the Warp and JAX renderers, and the C MuJoCo baselines. Build the folders with
# `WARP=1 bash experiments/device/build_carry.sh`. BUDGET_S bounds the whole call; ENVS the env counts;
# PHYSICS (default warp,jax); RENDERERS (default warp,jax); CPU_TICKS the C baselines' ticks (default 100).
T0=$(date +%s)
set -e
[ -f .wpA/warp.so.xz.part00 ] || { echo "no .wpA here: the machine was not warm from call A (carry .wpA again)"; exit 3; }
mkdir -p /tmp/dev/site
tar xJf .simx/sim.tar.xz -C /tmp/dev
tar xJf .wpB/warp_py.tar.xz -C /tmp/dev/site
cat .wpA/warp.so.xz.part00 .wpB/warp.so.xz.part01 | xz -d > /tmp/dev/site/warp/bin/warp.so
[ "$(md5sum < /tmp/dev/site/warp/bin/warp.so | cut -d' ' -f1)" = "$(cat .wpA/warp.so.md5)" ] \
  || { echo "joined warp.so does not match the wheel's md5"; exit 4; }
set +e
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > $OUT/gpu_b.txt
lscpu > $OUT/lscpu.txt 2>&1; grep -E 'Model name|^CPU\(s\)|Thread' $OUT/lscpu.txt
export PYTHONPATH=/tmp/dev/site:/tmp/site WAM_G1_ASSETS=/tmp/dev/g1 PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_MEM_FRACTION=.6
python3 -c "import warp, mujoco, mujoco.mjx; print('warp', warp.__version__, 'mujoco', mujoco.__version__)" 2>&1 | tail -3
L=$(( ${BUDGET_S:-560} - ($(date +%s) - T0) ))
timeout $((L - 5)) python3 -m experiments.bench_mjx --envs ${ENVS:-4096} --physics ${PHYSICS:-warp,jax} --renderers ${RENDERERS:-warp,jax} \
  --steps 64 --cpu-ticks ${CPU_TICKS:-100} --deadline-s $((L - 90)) --out $OUT/bench_mjx > $OUT/bench_mjx.log 2>&1
tail -40 $OUT/bench_mjx.log
