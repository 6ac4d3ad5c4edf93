"""A guard for MJX-JAX on CPU-only machines: jaxlib's batched CPU Cholesky can hang a small thread pool.

jaxlib 0.10's LAPACK Cholesky (MJX-JAX factorises the mass matrix, the implicit integrator's matrix and the
Newton solver's Hessian with it, batched by ``vmap`` over envs) splits a big enough batch into tasks on
XLA's intra-op thread pool and waits for them *from a pool thread*. When every pool thread is such a
waiter (two concurrent factorisations on a 2-core machine), no thread is left to run the queued tasks and
the process hangs at 0 % CPU. Seen on retrieve_item and do_laundry at 8 and 20 envs on the 2-core machine
(4 envs stay below the split; kick_soccer, pnp_bottle and wipe_board ran at 20). With one pool thread the
batch is run inline, so :func:`pin_one_core_for_cpu_jax` restricts the process to one CPU before JAX creates
its CPU client. The results are the same; only the speed differs. GPUs use cuSOLVER: never pinned.
"""

from __future__ import annotations

import importlib.util
import os


def cpu_only_jax() -> bool:
    """Whether JAX will run on CPU (JAX_PLATFORMS=cpu, or no CUDA plugin installed); does not start JAX."""
    if os.environ.get("JAX_PLATFORMS", "") == "cpu":
        return True
    return not any(importlib.util.find_spec(f"jax_cuda{v}_plugin") for v in (12, 13))


def pin_one_core_for_cpu_jax() -> bool:
    """On a CPU-only JAX with more than one usable core: restrict this process to one core (module
    docstring). Must run before JAX creates its CPU client. Returns whether it pinned."""
    from jax._src import xla_bridge

    if not cpu_only_jax() or not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) == 1:
        return False
    if xla_bridge.backends_are_initialized():
        raise RuntimeError("pin_one_core_for_cpu_jax must run before JAX creates its CPU client (any jax "
                           "computation, jax.devices() or jax.default_backend() creates it)")
    os.sched_setaffinity(0, {pinned_core()})
    return True


def pinned_core() -> int:
    """The core to pin this process to: the allowed core idlest over the next 0.2 s (from /proc/stat), so
    that pinned processes started side by side (two ``measure --sim jax`` runs) spread over the cores
    instead of sharing one; by process id where /proc/stat is not readable."""
    import time

    cores = sorted(os.sched_getaffinity(0))

    def idle():
        with open("/proc/stat") as f:  # "cpuN user nice system idle iowait ..."
            rows = [line.split() for line in f if line.startswith("cpu") and line[3].isdigit()]
        return {int(r[0][3:]): int(r[4]) + int(r[5]) for r in rows}

    try:
        a = idle()
        time.sleep(0.2)
        b = idle()
        return max(cores, key=lambda c: (b.get(c, 0) - a.get(c, 0), -c))
    except (OSError, ValueError, IndexError):
        return cores[os.getpid() % len(cores)]
