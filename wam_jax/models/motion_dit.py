"""The Motion DiT: a DiT-B flow-matching action head (DiT4DiT / GR00T FlowmatchingActionHead shape).

Shapes (B batch, H horizon = 16, A action_dim = 66, S state_dim = 64, L video tokens, Dv video width,
D = width = 768, E = num_embodiments = 32):

    state (B, S) --[per-embodiment MLP S->2560->D, ReLU]--> state token (B, 1, D)
    noisy actions (B, H, A), bucket = floor(1000 t)
        --[per-embodiment action encoder: W1 A->D, concat sinusoid(bucket) (D), W2 2D->D + swish, W3 D->D]
        + learned position table rows 0..H-1                  --> action tokens (B, H, D)
    x = [state token, action tokens]                           (B, 1 + H, D)
    temb = MLP(sinusoid_256(bucket))                           (B, D)
    16 blocks: even = cross-attention to the video features (K/V Dv -> D), odd = self-attention;
        x += Drop(Drop(Attn(AdaLN(x, temb))));  x += FF(LN(x))    (AdaLN (scale, shift), FF 4x tanh-GELU)
    final AdaLN (shift, scale), Linear D->2560, per-embodiment decoder 2560->2560->A (ReLU)
    velocity = last H tokens                                   (B, H, A)

Per-embodiment projectors (state encoder, action encoder, decoder) are GR00T's CategorySpecificLinear:
weights (E, in, out) gathered by ``embodiment_id``; the trunk is shared. Parameters are fp32 with
logical axis names; matmuls run in ``dtype`` (bf16 by default); LayerNorm, modulation and the timestep
MLP run in fp32. The video K/V and the state token do not depend on the flow time, so
:meth:`MotionDiT.context` computes them once and :meth:`MotionDiT.velocity` reuses them across the
Euler steps (``__call__`` = both).
"""

from __future__ import annotations

import math
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from wam_jax import flow
from wam_jax.configs import MotionDiTConfig
from wam_jax.flow import time_bucket
from wam_jax.nn.attention import attention, resolve_attention_impl

Array = jax.Array
Dtype = Any


def torch_linear_init(fan_in: int):
    """PyTorch's default Linear init (kaiming-uniform a=sqrt(5)): U(-1/sqrt(fan_in), 1/sqrt(fan_in))."""
    bound = 1.0 / math.sqrt(max(fan_in, 1))

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


class Linear(nn.Module):
    """Dense layer with fp32 params, logical axes ``axes = (in_axis, out_axis)``, compute in ``dtype``."""

    features: int
    axes: tuple[str | None, str | None]
    dtype: Dtype = jnp.bfloat16
    use_bias: bool = True

    @nn.compact
    def __call__(self, x: Array) -> Array:
        fan_in = x.shape[-1]
        kernel = self.param("kernel", nn.with_logical_partitioning(torch_linear_init(fan_in), self.axes),
                            (fan_in, self.features), jnp.float32)
        y = jnp.dot(x.astype(self.dtype), kernel.astype(self.dtype))
        if self.use_bias:
            bias = self.param("bias", nn.with_logical_partitioning(torch_linear_init(fan_in), (self.axes[1],)),
                              (self.features,), jnp.float32)
            y = y + bias.astype(self.dtype)
        return y


class CategorySpecificLinear(nn.Module):
    """GR00T's per-category linear: W (E, in, out) ~ 0.02 N(0,1), b (E, out) = 0, gathered by id.

    ``x`` (B, ..., in), ``ids`` (B,) int32 -> (B, ..., out). An id outside [0, E) gathers NaN weights
    (``mode="fill"``), so a bad embodiment id poisons the output instead of silently reusing a slot.
    ``x`` may also hold r adjacent copies of each sample (B * r, ..., in) with ``ids`` (B,) (the
    repeated diffusion steps): each sample's weights are then gathered once for its r copies instead of
    r times (a (B * r, in, out) gather of 2560 x 2560 matrices is most of the head's memory traffic).
    :meth:`select` + :meth:`apply_selected` split the gather from the matmul, so the Euler sampler
    gathers once per chunk instead of once per step (same numbers).
    """

    num_categories: int
    in_features: int
    features: int
    axes: tuple[str | None, str | None]
    dtype: Dtype = jnp.bfloat16

    def setup(self):
        self.kernel = self.param("kernel", nn.with_logical_partitioning(nn.initializers.normal(0.02),
                                                                        ("embodiment",) + self.axes),
                                 (self.num_categories, self.in_features, self.features), jnp.float32)
        self.bias = self.param("bias", nn.with_logical_partitioning(nn.initializers.zeros,
                                                                    ("embodiment", self.axes[1])),
                               (self.num_categories, self.features), jnp.float32)

    def select(self, ids: Array) -> dict:
        """``ids`` (B,) -> ``{"w": (B, in, out), "b": (B, out)}`` in ``dtype`` (NaN rows for bad ids)."""
        ids = ids.astype(jnp.int32)
        return {"w": jnp.take(self.kernel, ids, axis=0, mode="fill", fill_value=jnp.nan).astype(self.dtype),
                "b": jnp.take(self.bias, ids, axis=0, mode="fill", fill_value=jnp.nan).astype(self.dtype)}

    def apply_selected(self, x: Array, selected: dict) -> Array:
        """``x`` (B * r, ..., in) with :meth:`select`'s weights of B samples -> (B * r, ..., out)."""
        w, b = selected["w"], selected["b"]
        if x.shape[-1] != self.in_features:
            raise ValueError(f"input has {x.shape[-1]} features, this projector takes {self.in_features}")
        if x.shape[0] % w.shape[0]:
            raise ValueError(f"batch {x.shape[0]} is not a multiple of the {w.shape[0]} embodiment ids")
        xs = x.astype(self.dtype).reshape(w.shape[0], -1, self.in_features)  # copies of a sample share its row
        y = jnp.einsum("bli,bio->blo", xs, w) + b[:, None, :]
        return y.reshape(x.shape[:-1] + (self.features,))

    def __call__(self, x: Array, ids: Array) -> Array:
        return self.apply_selected(x, self.select(ids))


# the projectors :meth:`MotionDiT.velocity` runs at every flow step (their weights live in the context)
STEP_PROJECTORS = ("action_enc1", "action_enc2", "action_enc3", "decoder1", "decoder2")


def cross_attends(block_index: int) -> bool:
    """Whether Motion-DiT block ``block_index`` cross-attends to the video features (even blocks) or
    self-attends (odd blocks)."""
    return block_index % 2 == 0


def sinusoid(t: Array, dim: int, *, flip_sin_to_cos: bool, shift: float) -> Array:
    """Sinusoidal embedding of a float array ``t`` (...,) -> (..., dim), fp32.

    freq_k = exp(-ln(1e4) k / (dim/2 - shift)), k = 0..dim/2-1; output [sin, cos] or, flipped, [cos, sin].
    The timestep encoder uses (256, flip, shift 1) (diffusers ``Timesteps``); the action encoder uses
    (768, no flip, shift 0).
    """
    half = dim // 2
    freqs = jnp.exp(-math.log(10000.0) * jnp.arange(half, dtype=jnp.float32) / (half - shift))
    ang = t.astype(jnp.float32)[..., None] * freqs
    sin, cos = jnp.sin(ang), jnp.cos(ang)
    return jnp.concatenate([cos, sin] if flip_sin_to_cos else [sin, cos], axis=-1)


def layer_norm(x: Array, eps: float) -> Array:
    """Affine-free LayerNorm over the last axis in fp32."""
    x = x.astype(jnp.float32)
    mean = jnp.mean(x, -1, keepdims=True)
    var = jnp.mean(jnp.square(x - mean), -1, keepdims=True)
    return (x - mean) * jax.lax.rsqrt(var + eps)


class Attention(nn.Module):
    """diffusers ``Attention`` as used by the DiT: q/k/v/out Linear with bias, SDPA scale 1/sqrt(hd),
    Dropout inside ``to_out``. ``kv`` = precomputed (k, v) each (B, S, heads, hd), or None = self.
    With precomputed ``kv`` of B samples, ``x`` may hold r adjacent copies per sample (B * r, L, D): the
    copies' queries are attended together as one (B, r * L) query row (exact: attention is per query),
    so K/V are never repeated."""

    num_heads: int
    head_dim: int
    dropout: float
    dtype: Dtype
    impl: str = "xla"  # "auto" | "xla" | "cudnn" (wam_jax.nn.attention.resolve_attention_impl)

    def setup(self):
        inner = self.num_heads * self.head_dim
        self.to_q = Linear(inner, ("embed", "heads"), self.dtype)
        self.to_k = Linear(inner, (None, "heads"), self.dtype)
        self.to_v = Linear(inner, (None, "heads"), self.dtype)
        # serving layout (wam.fuse_qkv): self-attention with one (D, 3 inner) kernel, created only there
        self.to_qkv = Linear(3 * inner, ("embed", "heads"), self.dtype)
        self.to_out = Linear(inner, ("heads", "embed"), self.dtype)
        self.drop = nn.Dropout(self.dropout)

    def _split(self, y: Array) -> Array:
        return y.reshape(y.shape[:-1] + (self.num_heads, self.head_dim))

    def project_kv(self, context: Array) -> tuple[Array, Array]:
        """(B, S, Dc) -> k, v (B, S, heads, hd)."""
        return self._split(self.to_k(context)), self._split(self.to_v(context))

    def __call__(self, x: Array, kv: tuple[Array, Array] | None, deterministic: bool) -> Array:
        if kv is None and self.has_variable("params", "to_qkv"):
            q, k, v = (self._split(y) for y in jnp.split(self.to_qkv(x), 3, axis=-1))
        else:
            q = self._split(self.to_q(x))
            k, v = self.project_kv(x) if kv is None else kv
        n = x.shape[0]
        if k.shape[0] != n:
            if n % k.shape[0]:
                raise ValueError(f"query batch {n} is not a multiple of the key/value batch {k.shape[0]}")
            q = q.reshape((k.shape[0], -1) + q.shape[2:])
        impl = resolve_attention_impl(self.impl, q.dtype, self.head_dim)
        o = attention(q, k.astype(q.dtype), v.astype(q.dtype), implementation=impl)
        o = o.reshape((n, -1) + o.shape[2:])
        o = self.to_out(o.reshape(o.shape[:-2] + (-1,)))
        return self.drop(o, deterministic=deterministic)


class MotionBlock(nn.Module):
    """One ``BasicTransformerBlock``: AdaLN -> (cross|self) attention -> +; LN -> FF -> +."""

    cfg: MotionDiTConfig
    cross: bool
    dtype: Dtype

    def setup(self):
        c = self.cfg
        self.norm1 = Linear(2 * c.width, ("embed", "adaln"), jnp.float32)  # (scale, shift) from SiLU(temb)
        self.attn = Attention(c.num_heads, c.width // c.num_heads, c.dropout, self.dtype, c.attention)
        self.attn_drop = nn.Dropout(c.dropout if c.final_dropout else 0.0)
        hidden = int(c.mlp_ratio * c.width)
        self.ff_in = Linear(hidden, ("embed", "mlp"), self.dtype)
        self.ff_out = Linear(c.width, ("mlp", "embed"), self.dtype)
        self.ff_drop1 = nn.Dropout(c.dropout)
        self.ff_drop2 = nn.Dropout(c.dropout if c.final_dropout else 0.0)

    def project_kv(self, features: Array) -> tuple[Array, Array]:
        return self.attn.project_kv(features)

    def modulation(self, temb: Array) -> Array:
        """AdaLN (scale, shift) of the attention norm from the flow-time embedding: (B, D) -> (B, 2D) fp32."""
        return self.norm1(nn.silu(temb))

    def __call__(self, x: Array, mod: Array, kv: tuple[Array, Array] | None, deterministic: bool) -> Array:
        """``mod`` (B|1, 2D): this block's :meth:`modulation`."""
        scale, shift = jnp.split(mod, 2, axis=-1)  # fp32 (B, D) each
        h = layer_norm(x, 1e-5) * (1.0 + scale[:, None]) + shift[:, None]
        a = self.attn(h.astype(self.dtype), kv if self.cross else None, deterministic)
        x = x + self.attn_drop(a, deterministic=deterministic).astype(jnp.float32)
        h = nn.gelu(self.ff_in(layer_norm(x, 1e-5).astype(self.dtype)), approximate=True)
        h = self.ff_out(self.ff_drop1(h, deterministic=deterministic))
        return x + self.ff_drop2(h, deterministic=deterministic).astype(jnp.float32)


class MotionDiT(nn.Module):
    """DiT-B motion head; see the module docstring. ``__call__`` matches the TEAM contract."""

    cfg: MotionDiTConfig
    dtype: Dtype = jnp.bfloat16

    def setup(self):
        c = self.cfg
        if c.width % c.num_heads:
            raise ValueError(f"motion.width {c.width} is not divisible by motion.num_heads {c.num_heads}")
        if c.horizon > c.max_seq_len:
            raise ValueError(f"motion.horizon {c.horizon} exceeds the position table (motion.max_seq_len "
                             f"{c.max_seq_len})")
        E = c.num_embodiments
        # per-embodiment projectors
        self.state_enc1 = CategorySpecificLinear(E, c.state_dim, c.hidden_size, (None, "motion_hidden"), self.dtype)
        self.state_enc2 = CategorySpecificLinear(E, c.hidden_size, c.width, ("motion_hidden", "embed"), self.dtype)
        self.action_enc1 = CategorySpecificLinear(E, c.action_dim, c.width, (None, "embed"), self.dtype)
        self.action_enc2 = CategorySpecificLinear(E, 2 * c.width, c.width, (None, "mlp"), self.dtype)
        self.action_enc3 = CategorySpecificLinear(E, c.width, c.width, ("mlp", "embed"), self.dtype)
        self.decoder1 = CategorySpecificLinear(E, c.hidden_size, c.hidden_size, ("motion_hidden", None), self.dtype)
        self.decoder2 = CategorySpecificLinear(E, c.hidden_size, c.action_dim, (None, None), self.dtype)
        self.pos_embed = self.param("pos_embed", nn.with_logical_partitioning(nn.initializers.normal(0.02),
                                                                              (None, "embed")),
                                    (c.max_seq_len, c.width), jnp.float32)
        # shared trunk
        self.time_lin1 = Linear(c.width, (None, "embed"), jnp.float32)
        self.time_lin2 = Linear(c.width, ("embed", None), jnp.float32)
        self.blocks = [MotionBlock(c, cross=cross_attends(i), dtype=self.dtype)
                       for i in range(c.num_blocks)]
        self.norm_out = Linear(2 * c.width, ("embed", "adaln"), jnp.float32)  # (shift, scale)
        self.proj_out = Linear(c.hidden_size, ("embed", "motion_hidden"), self.dtype)

    # ------------------------------------------------------------------------------------ pieces
    def context(self, state: Array, video_features: Array, embodiment_id: Array) -> dict:
        """Flow-time-independent inputs: state token (B, 1, D), per-cross-block video K/V and the
        per-step projectors' gathered weights (:meth:`CategorySpecificLinear.select` by ``embodiment_id``)."""
        c = self.cfg
        if state.shape[-1] != c.state_dim:
            raise ValueError(f"state must be (B, {c.state_dim}), got {tuple(state.shape)}")
        s = self.state_enc2(nn.relu(self.state_enc1(state[:, None, :], embodiment_id)), embodiment_id)
        feats = video_features.astype(self.dtype)
        kvs = [blk.project_kv(feats) if blk.cross else None for blk in self.blocks]
        # the per-step projectors' weights, gathered once here rather than at every Euler step
        proj = {name: getattr(self, name).select(embodiment_id) for name in STEP_PROJECTORS}
        # Materialise the context once. Without the barrier XLA fuses its last cheap ops into each Euler
        # step's consumers and recomputes them there: on an H100 the state token's M=1 matmul (a
        # 2560x768 reduction) landed in every step's token concatenation (82 us x 4 per chunk), and the
        # video K/V bias adds ran again before each step's cross-attention.
        return jax.lax.optimization_barrier({"state_token": s, "kv": kvs, "projectors": proj})

    def time_conditioning(self, t: Array) -> dict:
        """Everything :meth:`velocity` derives from the flow time alone: ``t`` (B,) ->
        ``{"block_mods": (num_blocks, B, 2D), "out_mod": (B, 2D), "tau": (B, D)}`` fp32 (the per-block
        AdaLN modulations, the final AdaLN's (shift, scale) and the action encoder's time sinusoid). The
        sampler's times are fixed, so a policy computes these once per Euler step at load."""
        c = self.cfg
        bucket = time_bucket(t, c.num_timestep_buckets).astype(jnp.float32)  # (B,)
        temb = self.time_lin2(nn.silu(self.time_lin1(sinusoid(bucket, 256, flip_sin_to_cos=True, shift=1.0))))
        return {"block_mods": jnp.stack([blk.modulation(temb) for blk in self.blocks]),
                "out_mod": self.norm_out(nn.silu(temb)),
                "tau": sinusoid(bucket, c.width, flip_sin_to_cos=False, shift=0.0)}

    def velocity(self, ctx: dict, noisy_actions: Array, t: Array, deterministic: bool = True,
                 time_cond: dict | None = None) -> Array:
        """Velocity (B, H, A) f32 for ``noisy_actions`` (B, H, A) at flow time ``t`` (B,) given :meth:`context`.

        ``noisy_actions`` and ``t`` may hold r adjacent copies per context row (B = r * context batch; the
        repeated diffusion steps of :meth:`loss`): the context is used as is, never repeated.
        ``time_cond``: :meth:`time_conditioning` of ``t`` (batch B or 1) precomputed, or None.
        """
        c = self.cfg
        B, H, A = noisy_actions.shape
        if A != c.action_dim or H > c.max_seq_len:
            raise ValueError(f"noisy_actions must be (B, H<={c.max_seq_len}, {c.action_dim}), got {noisy_actions.shape}")
        proj = ctx["projectors"]

        def project(name: str, x: Array) -> Array:
            return getattr(self, name).apply_selected(x, proj[name])

        tc = self.time_conditioning(t) if time_cond is None else time_cond
        # action encoder: the same bucket sinusoid on every token
        a = project("action_enc1", noisy_actions)
        tau = jnp.broadcast_to(tc["tau"][:, None, :], (B, H, c.width)).astype(a.dtype)
        a = project("action_enc3", nn.swish(project("action_enc2", jnp.concatenate([a, tau], -1))))
        a = a.astype(jnp.float32) + self.pos_embed[:H][None]
        s = ctx["state_token"].astype(jnp.float32)
        s = jnp.repeat(s, B // s.shape[0], axis=0) if s.shape[0] != B else s
        x = jnp.concatenate([s, a], axis=1)  # (B, 1+H, D) fp32 residual
        for i, (blk, kv) in enumerate(zip(self.blocks, ctx["kv"], strict=True)):
            x = blk(x, tc["block_mods"][i], kv, deterministic)
        shift, scale = jnp.split(tc["out_mod"], 2, axis=-1)
        x = layer_norm(x, 1e-6) * (1.0 + scale[:, None]) + shift[:, None]
        y = self.proj_out(x[:, -H:].astype(self.dtype))
        y = project("decoder2", nn.relu(project("decoder1", y)))
        return y.astype(jnp.float32)

    def sampler_time_conditioning(self, batch: int = 1) -> dict:
        """:meth:`time_conditioning` at each Euler step of :meth:`sample`, stacked on a leading steps axis."""
        steps = [self.time_conditioning(jnp.full((batch,), t, jnp.float32))
                 for t in flow.inference_times(self.cfg.num_inference_steps)]
        return jax.tree.map(lambda *xs: jnp.stack(xs), *steps)

    def sample(self, ctx: dict, rng: Array, action_mask: Array | None = None,
               time_cond: dict | None = None) -> Array:
        """Euler-integrate ``num_inference_steps`` steps from N(0, I) noise: (B, H, A) f32 actions.

        ``action_mask`` (B, H, A) or (A,) zeroes the padded dims of the noisy input at every step (as in
        training, see :meth:`loss`) and of the result; None = every dim valid. ``time_cond``:
        :meth:`sampler_time_conditioning` precomputed (same numbers), or None.
        """
        c = self.cfg
        b = ctx["state_token"].shape[0]
        noise = jax.random.normal(rng, (b, c.horizon, c.action_dim), jnp.float32)
        m = None if action_mask is None else jnp.broadcast_to(action_mask, noise.shape).astype(jnp.float32)
        if time_cond is not None and time_cond["tau"].shape[0] != c.num_inference_steps:
            raise ValueError(f"time_cond has {time_cond['tau'].shape[0]} steps, the sampler takes "
                             f"motion.num_inference_steps = {c.num_inference_steps}")

        def vf(x, t, i):
            tc = None if time_cond is None else jax.tree.map(lambda a: a[i], time_cond)
            return self.velocity(ctx, x if m is None else x * m, t, time_cond=tc)

        out = flow.euler_sample(vf, noise if m is None else noise * m, c.num_inference_steps, with_step=True)
        return out if m is None else out * m

    def loss(self, ctx: dict, actions: Array, action_mask: Array, rng: Array, repeats: int = 1,
             deterministic: bool = True) -> tuple[Array, dict]:
        """Flow-matching loss of the motion head given :meth:`context` (B rows) and clean actions (B, H, A).

        Each sample is repeated ``repeats`` times (the context is neither recomputed nor repeated; copies adjacent, see ``flow.repeat_batch``) with fresh
        ``t = min(Beta(1.5, 1) / 0.999, 1)`` and noise per copy. Padded dims (``action_mask`` False) are
        zeroed in the noisy input and excluded from the masked global mean, so whatever the target holds
        there changes neither the loss nor the gradients.
        """
        c = self.cfg
        if actions.ndim != 3 or actions.shape[1:] != (c.horizon, c.action_dim):
            raise ValueError(f"actions must be (B, {c.horizon}, {c.action_dim}), got {tuple(actions.shape)}")
        mask = jnp.broadcast_to(action_mask, actions.shape)
        # only the actions are repeated: the context (state token, video K/V) stays at B rows and the
        # projectors / cross-attention group the adjacent copies (see CategorySpecificLinear, Attention)
        x0, mask = flow.repeat_batch((actions.astype(jnp.float32), mask), repeats)
        k_t, k_n = jax.random.split(rng)
        t = flow.sample_motion_time(k_t, (x0.shape[0],), c.noise_beta_alpha, c.noise_beta_beta, c.noise_s)
        noise = jax.random.normal(k_n, x0.shape, jnp.float32)
        mf = mask.astype(jnp.float32)
        x_t = flow.interpolate(x0 * mf, noise, t) * mf
        v = self.velocity(ctx, x_t, t, deterministic)
        loss = flow.masked_mse(v, flow.velocity_target(x0 * mf, noise), mask)
        return loss, {"motion_t_mean": jnp.mean(t)}

    def __call__(self, noisy_actions: Array, t: Array, state: Array, video_features: Array,
                 embodiment_id: Array, deterministic: bool = True) -> Array:
        """(B, H, 66) noisy actions, (B,) flow time, (B, 64) state, (B, L, Dv) features, (B,) ids -> (B, H, 66)."""
        ctx = self.context(state, video_features, embodiment_id)
        return self.velocity(ctx, noisy_actions, t, deterministic)


# ------------------------------------------------------------------------------------ param counts
PROJECTOR_GROUPS = {
    "state_encoder": ("state_enc1", "state_enc2"),
    "action_encoder": ("action_enc1", "action_enc2", "action_enc3"),
    "decoder": ("decoder1", "decoder2"),
}


def param_breakdown(params: dict, num_embodiments: int) -> dict[str, int]:
    """Parameter counts of a Motion DiT params tree (arrays or ShapeDtypeStructs), by module.

    Keys: ``trunk`` (blocks + timestep MLP + final AdaLN + 768->2560 projection), ``position_table``,
    per-embodiment ``<group>_per_slot`` and ``<group>_all_slots`` for the state encoder, action encoder
    and decoder, ``total_one_slot`` (the DiT4DiT-sized head, ~163M at DiT-B) and ``total``.
    """
    def count(tree) -> int:
        return int(sum(math.prod(x.shape) for x in jax.tree.leaves(tree)))

    params = nn.unbox(params)
    out: dict[str, int] = {}
    proj_keys = {k for ks in PROJECTOR_GROUPS.values() for k in ks}
    trunk = {k: v for k, v in params.items() if k not in proj_keys and k != "pos_embed"}
    out["trunk"] = count(trunk)
    out["position_table"] = count(params["pos_embed"])
    one = out["trunk"] + out["position_table"]
    for group, keys in PROJECTOR_GROUPS.items():
        n = count({k: params[k] for k in keys})
        out[f"{group}_all_slots"] = n
        out[f"{group}_per_slot"] = n // num_embodiments
        one += n // num_embodiments
    out["total_one_slot"] = one
    out["total"] = count(params)
    return out
