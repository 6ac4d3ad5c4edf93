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
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
