"""One set of XLA:CPU options for tests that compile a lot: LLVM -O0 without the MLIR fusion emitters.

The tiny MotionWAM train step compiles ~3.5x faster on 2 cores (40 -> 11 s) and ``bench_infer
--run.quick`` takes half the time. The jaxprs are the same; only the CPU code XLA emits is less optimised,
and every process of a test uses the same options, so bitwise comparisons between them stay valid.
"""

# as ``jax.jit(..., compiler_options=...)`` takes them (the ``fast_cpu_compile`` fixture)
FAST_CPU_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True,
                    "xla_cpu_use_fusion_emitters": False}
# the same options as XLA_FLAGS, for subprocesses
FAST_XLA_FLAGS = " ".join(f"--{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in FAST_CPU_COMPILE.items())
