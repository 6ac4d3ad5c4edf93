"""GPU conformance of the fused cuDNN attention in the Motion DiT against XLA's attention.

    WAM_SYSTEM_PYTHON=1 python -m experiments.check_attention --config cosmos2b --out $OUT/check_attention.json

The test suite runs on CPU, where ``attention="auto"`` resolves to XLA; this checks, on the accelerator
with the preset's compute dtype, that ``model.motion.attention="cudnn"`` gives the same sampled chunk
(inference: 4 Euler steps, cross- and self-attention blocks) and the same loss and gradients (training:
repeated diffusion steps, whose copies attend as one query row) as ``"xla"``. Prints max |diff|
relative to the XLA value's max magnitude; exits 1 above ``--tol``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="cosmos2b")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--features", type=int, default=588, help="video feature tokens (cosmos2b: 3 x 14 x 14)")
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--tol", type=float, default=0.05, help="bf16 tolerance on the relative max |diff|")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)

    import flax.linen as nn
    import jax
    import jax.numpy as jnp
    import numpy as np

    from wam_jax.configs import get_config
    from wam_jax.models.motion_dit import MotionDiT

    cfg = get_config(args.config).model
    dt = jnp.dtype(cfg.compute_dtype)
    dv = cfg.video.model_channels
    rs = np.random.default_rng(0)
    b, c = args.batch, cfg.motion
    state = jnp.asarray(rs.standard_normal((b, c.state_dim)), jnp.float32)
    feats = jnp.asarray(rs.standard_normal((b, args.features, dv)), jnp.float32)
    eid = jnp.zeros((b,), jnp.int32)
    actions = jnp.asarray(rs.uniform(-1, 1, (b, c.horizon, c.action_dim)), jnp.float32)
    mask = jnp.ones((c.action_dim,), bool)
    models = {k: MotionDiT(dataclasses.replace(c, attention=k), dt) for k in ("xla", "cudnn")}
    x0 = jnp.zeros((b, c.horizon, c.action_dim), jnp.float32)
    params = nn.unbox(jax.jit(models["xla"].init)(jax.random.PRNGKey(0), x0, jnp.ones((b,)), state, feats, eid))["params"]

    def sample(m):
        return jax.jit(lambda p: m.apply({"params": p}, state, feats, eid, method=lambda mod, s, f, e:
                                         mod.sample(mod.context(s, f, e), jax.random.PRNGKey(1))))

    def loss_grad(m):
        def loss(p):
            return m.apply({"params": p}, state, feats, eid, method=lambda mod, s, f, e: mod.loss(
                mod.context(s, f, e), actions, mask, jax.random.PRNGKey(2), repeats=args.repeats)[0])
        return jax.jit(jax.value_and_grad(loss))

    res = {"config": args.config, "device": str(jax.devices()[0].device_kind), "backend": jax.default_backend(),
           "compute_dtype": cfg.compute_dtype, "batch": b, "feature_tokens": args.features, "repeats": args.repeats}
    out = {k: (sample(m)(params), *loss_grad(m)(params)) for k, m in models.items()}

    def rel(a, ref):
        a, ref = np.asarray(a, np.float64), np.asarray(ref, np.float64)
        return float(np.max(np.abs(a - ref)) / max(np.max(np.abs(ref)), 1e-12))

    (s_x, l_x, g_x), (s_c, l_c, g_c) = out["xla"], out["cudnn"]
    res["sample_rel_max_diff"] = rel(s_c, s_x)
    res["loss_xla"], res["loss_cudnn"] = float(l_x), float(l_c)
    res["loss_rel_diff"] = rel(l_c, l_x)
    res["grad_rel_max_diff"] = max(rel(a, r) for a, r in zip(jax.tree.leaves(g_c), jax.tree.leaves(g_x), strict=True))
    res["ok"] = all(res[k] <= args.tol for k in ("sample_rel_max_diff", "loss_rel_diff", "grad_rel_max_diff"))
    print(json.dumps(res, indent=2))
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(res, f, indent=2)
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
