"""GPU preflight of ``video.block_loop="vjp"`` (seconds): toy blocks through
``wam_jax.models.block_loop`` against ``lax.scan``, grads compared, and the compiled program checked for
the uninitialised buffers (no zero fill of the stacks). Prints one line; exit 1 on a mismatch.

    python -m experiments.device.check_block_loop
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
from jax import lax

from wam_jax.models.block_loop import block_loop

L = 4
DOTS = jax.checkpoint_policies.dots_with_no_batch_dims_saveable


def block(p, x, c, xs_i):
    h = jnp.tanh((x * (1 + c)) @ p["w1"] + xs_i)
    return x + jnp.sin(h @ p["w2"])


def main() -> int:
    jax.config.update("jax_default_matmul_precision", "highest")  # fp32 GEMMs (no TF32): a tight comparison
    k = jax.random.split(jax.random.key(0), 5)
    params = {"w1": jax.random.normal(k[0], (L, 256, 1024)) * 0.05, "w2": jax.random.normal(k[1], (L, 1024, 256)) * 0.05}
    x, c = jax.random.normal(k[2], (512, 256)), jax.random.normal(k[3], (256,))
    xs = jax.random.normal(k[4], (L, 512, 1024))
    step = jax.checkpoint(block, policy=DOTS, prevent_cse=False)

    def scanned(params, x, c, xs):
        return lax.scan(lambda x, a: (step(a[0], x, c, a[1]), None), x, (params, xs))[0]

    def looped(params, x, c, xs):
        return block_loop(block, params, x, c, xs, length=L, policy=DOTS)

    grads = [jax.jit(jax.grad(lambda *a, f=f: jnp.sum(f(*a) ** 2), argnums=(0, 1, 2, 3))) for f in (scanned, looped)]
    want, got = (g(params, x, c, xs) for g in grads)
    err = max(float(jnp.max(jnp.abs(a - b)) / (jnp.max(jnp.abs(b)) + 1e-30))
              for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True))
    hlo = grads[1].lower(params, x, c, xs).compile().as_text()
    allocs = hlo.count("AllocateBuffer")
    ok = err < 1e-4
    print(f"block_loop preflight {'ok' if ok else 'FAILED'} on {jax.devices()[0].device_kind}: max relative grad "
          f"difference {err:.2e}, {allocs} AllocateBuffer in the compiled program")
    if "--time" in sys.argv:
        time_both(scanned, looped)
    return 0 if ok else 1


def time_both(scanned, looped, rows: int = 16384, width: int = 2048, iters: int = 10):
    """Gradient step time of both loops on larger toy blocks (bf16, stacks of a few GB): the difference is
    about the scan's zero fill of its stacks."""
    import time

    k = jax.random.split(jax.random.key(1), 5)
    bf = jnp.bfloat16
    params = {"w1": (jax.random.normal(k[0], (L, width, 4 * width)) * 0.02).astype(bf),
              "w2": (jax.random.normal(k[1], (L, 4 * width, width)) * 0.02).astype(bf)}
    x, c = jax.random.normal(k[2], (rows, width), bf), jax.random.normal(k[3], (width,), bf)
    xs = jax.random.normal(k[4], (L, rows, 4 * width), bf)
    for name, f in (("scan", scanned), ("vjp loop", looped)):
        g = jax.jit(jax.grad(lambda *a, f=f: jnp.sum(f(*a).astype(jnp.float32) ** 2), argnums=(0, 1)))
        jax.block_until_ready(g(params, x, c, xs))
        t0 = time.perf_counter()
        for _ in range(iters):
            out = g(params, x, c, xs)
        jax.block_until_ready(out)
        print(f"  {name}: {(time.perf_counter() - t0) / iters * 1e3:.2f} ms per grad step "
              f"({L} blocks, x bf16[{rows},{width}], MLP width {4 * width})")


if __name__ == "__main__":
    sys.exit(main())
