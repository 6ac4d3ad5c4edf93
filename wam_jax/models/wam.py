"""MotionWAM: the Video DiT, Wan VAE, text encoder and Motion DiT composed into one linen module.

Inference (:meth:`MotionWAM.sample_actions`, one call per action chunk; B batch)::

    frame t0 uint8 (B, H, W, 3) --VAE encode (one frame)--> cond latent (B, 1, h, w, 16)
    future latents (B, T-1, h, w, 16) = N(0, I) at net time feature_sigma (~200/201), cond at 1e-4, mask 1
    --Video DiT, stopped after hook_block--> features (B, T*(h/2)*(w/2), 2048)
    --Motion DiT, 4 Euler steps from t = 1--> normalised action chunk (B, H, 66)

With ``wam.future_flow_steps = N > 1`` the future latents are first denoised by N - 1 full Video-DiT
Euler steps (sigma_f -> sigma_f / N) and the features are read on the N-th pass (the iterative regime
of Cosmos-Policy-like WAMs).

Training (:meth:`MotionWAM.loss`):
  * video FM loss: a full pass on ``x_t = (1 - t) x0 + t z`` over the future latents, t ~ U(0, 1) per
    sample, the conditioning frame pinned to its clean latent (net time 1e-4, mask 1) and its velocity
    replaced by the exact one (so only future frames contribute); mean over future latent elements.
  * motion FM loss (stages 2, 3): features from the hooked feature pass; the motion head sees each
    sample ``repeats`` times with fresh Beta-time and noise; masked global mean over valid action dims.
    The motion loss reaches the Video DiT through the features unless ``wam.detach_video_features``.
  * stage 1: video loss only; stages 2/3: ``motion_loss_weight * motion + video_loss_weight * video``.

The VAE is frozen (its encoder output is stop-gradiented). Dropout needs ``rngs={"dropout": key}`` in
``apply`` when ``deterministic=False``; all sampling noise comes from the explicit ``rng`` arguments.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from wam_jax import flow
from wam_jax.configs import ModelConfig
from wam_jax.models.motion_dit import MotionDiT
from wam_jax.models.text import TextEncoder
from wam_jax.models.vae import WanVAE, frames_to_unit
from wam_jax.models.video_dit import VideoDiT

Array = jax.Array
PARAM_KEYS = ("video", "vae", "text", "motion")
MOTION_KEYS = ("state", "actions", "action_mask", "embodiment_id")


def num_latent_frames(num_frames: int) -> int:
    """Causal Wan VAE: 1 + (F - 1) // 4 latent frames for F pixel frames (F = 1 + 4k)."""
    if num_frames < 1 or (num_frames - 1) % 4:
        raise ValueError(f"wam.num_frames must be 1 + 4k for the causal VAE, got {num_frames}")
    return 1 + (num_frames - 1) // 4


class MotionWAM(nn.Module):
    """The composed model. Params top-level keys: ``video``, ``vae``, ``text``, ``motion``."""

    cfg: ModelConfig
    remat: str = "none"  # Video-DiT block remat (video_dit.REMAT_POLICIES); training passes train.remat

    def setup(self):
        c = self.cfg
        dtype = jnp.dtype(c.compute_dtype)
        self.video = VideoDiT(c.video, dtype, remat=self.remat)
        self.vae = WanVAE(c.vae, dtype)
        self.text = TextEncoder(c.text, c.video.text_embed_dim)
        self.motion = MotionDiT(c.motion, dtype)

    # ------------------------------------------------------------------------------------ helpers
    @property
    def _latent_shape(self) -> tuple[int, int, int]:
        """(T, h, w) latent grid of one training window."""
        w = self.cfg.wam
        side = w.image_size // 8
        return num_latent_frames(w.num_frames), side, side * w.num_views

    def _frame_inputs(self, cond: Array, future: Array, t_future: Array) -> tuple[Array, Array, Array]:
        """Concatenate cond (B, nc, ...) and future (B, nf, ...) latents; per-frame mask and net time."""
        b, nc = cond.shape[:2]
        nf = future.shape[1]
        latents = jnp.concatenate([cond.astype(jnp.float32), future.astype(jnp.float32)], axis=1)
        mask = jnp.concatenate([jnp.ones((b, nc)), jnp.zeros((b, nf))], axis=1).astype(jnp.float32)
        t_f = jnp.broadcast_to(jnp.asarray(t_future, jnp.float32).reshape(-1, 1), (b, nf))
        times = jnp.concatenate([jnp.full((b, nc), self.cfg.wam.cond_frame_time, jnp.float32), t_f], axis=1)
        return latents, mask, times

    def encode_frames(self, frames: Array) -> Array:
        """uint8 (B, F, H, W, 3) -> normalised latent mean (B, 1 + (F-1)//4, H/8, W/8, 16), no gradient."""
        return jax.lax.stop_gradient(self.vae.encode(frames_to_unit(frames)))

    def text_embeddings(self, prompt_rows: Array) -> Array:
        """Prompt-table rows -> (B, N, text_embed_dim) embeddings for the Video DiT's cross-attention."""
        return self.text(prompt_rows)

    def video_features(self, cond: Array, text_emb: Array, rng: Array, time_cond: dict | None = None,
                       text_kv: tuple[Array, Array] | None = None, text_projected: bool = False) -> Array:
        """Hooked feature pass: cond latents (B, nc, h, w, 16) -> (B, L, model_channels) block activations.

        Future latents start as pure N(0, I) noise at net time ``feature_sigma``; with
        ``future_flow_steps = N > 1`` they are first denoised N - 1 Euler steps by full passes.
        ``time_cond``: the hooked pass's :class:`~wam_jax.models.video_dit.TimeConditioning` (see
        :func:`serving_time_conditioning`; one-pass regime only), or None. ``text_kv``: the hooked
        pass's cross-attention K/V of ``text_emb`` (:func:`serving_text_kv`; one-pass regime only), or None.
        ``text_projected``: ``text_emb`` is the Video DiT's ``project_text`` output already.
        """
        w = self.cfg.wam
        b, nc, h, wd, ch = cond.shape
        nf = self._latent_shape[0] - nc
        if nf < 1:
            raise ValueError(f"wam.num_frames={w.num_frames} leaves no future latent frame after "
                             f"{nc} conditioning frame(s)")
        x = jax.random.normal(rng, (b, nf, h, wd, ch), jnp.float32)
        n = w.future_flow_steps
        if n < 1:
            raise ValueError(f"wam.future_flow_steps must be >= 1, got {n}")
        if (time_cond is not None or text_kv is not None) and n != 1:
            raise ValueError("a precomputed time_cond / text_kv covers the one-pass regime only "
                             f"(wam.future_flow_steps = {n})")
        times = feature_pass_times(self.cfg)
        for i in range(n - 1):
            lat, mask, tt = self._frame_inputs(cond, x, jnp.full((b,), times[i]))
            v = self.video(lat, mask, tt, text_emb, text_projected=text_projected)
            x = x - (times[i] - times[i + 1]) * v[:, nc:]
        lat, mask, tt = self._frame_inputs(cond, x, jnp.full((b,), times[-1]))
        return self.video.features(lat, mask, tt, text_emb, time_cond=time_cond, text_kv=text_kv,
                                   text_projected=text_projected)

    # ---------------------------------------------------------------------------------- inference
    def sample_actions(self, frames_t0: Array, state: Array, prompt_rows: Array, embodiment_id: Array,
                       rng: Array, action_mask: Array | None = None, round_tokens: bool = False,
                       time_cond: dict | None = None, text_kv: tuple[Array, Array] | None = None) -> Array:
        """One action chunk per sample.

        Args:
          frames_t0: uint8 (B, H, W, 3) current egocentric frame (views side by side on W).
          state: (B, state_dim) normalised proprio (zero-padded).
          prompt_rows: (B, ...) rows of the prompt table (see ``wam_jax.models.text``).
          embodiment_id: (B,) int32 slot of each sample's embodiment projectors.
          rng: PRNG key for the future-latent noise and the action noise.
          action_mask: optional (B, H, A) / (A,) validity mask of the embodiment's action dims (padded
            dims are held at zero, as in training); None = all dims valid.
          round_tokens: snap the 64 motion-token values to the FSQ grid (only meaningful when the
            action normalisation is the identity on the token dims; the policy rounds after
            un-normalising instead).
          time_cond: :func:`serving_time_conditioning` of these params (the same numbers, with every
            input that depends only on the fixed flow times computed once), or None.
          text_kv: the prompts' cross-attention K/V (:func:`serving_text_kv`, gathered to (n_blocks, B,
            N, heads, hd) each), or None (projected from ``prompt_rows`` in the pass).

        Returns:
          (B, H, action_dim) f32 normalised action chunk.
        """
        c = self.cfg
        if frames_t0.ndim != 4 or frames_t0.shape[-1] != 3:
            raise ValueError(f"frames_t0 must be uint8 (B, H, W, 3), got {frames_t0.shape}")
        if c.wam.num_cond_latent_frames != 1:
            raise ValueError("sample_actions encodes one conditioning frame; set wam.num_cond_latent_frames=1 "
                             f"(got {c.wam.num_cond_latent_frames})")
        k_feat, k_act = jax.random.split(rng)
        cond = self.encode_frames(frames_t0[:, None])  # (B, 1, h, w, 16)
        tc = time_cond or {}
        feats = self.video_features(cond, self.text_embeddings(prompt_rows), k_feat, tc.get("video"), text_kv)
        ctx = self.motion.context(state, feats, embodiment_id)
        actions = self.motion.sample(ctx, k_act, action_mask, tc.get("motion"))
        if round_tokens:
            from wam_jax.motion_tokens import TOKEN_SLICE, quantize

            actions = actions.at[..., TOKEN_SLICE].set(quantize(actions[..., TOKEN_SLICE]))
        return actions

    # ------------------------------------------------------------------------------------- losses
    def video_loss(self, latents: Array, text_emb: Array, rng: Array,
                   text_projected: bool = False) -> tuple[Array, dict]:
        """Video FM loss on clean latents (B, T, h, w, 16); the first ``num_cond_latent_frames`` are cond.
        ``text_projected``: ``text_emb`` is the Video DiT's ``project_text`` output already."""
        nc = self.cfg.wam.num_cond_latent_frames
        cond, x0 = latents[:, :nc], latents[:, nc:]
        k_t, k_z = jax.random.split(rng)
        t = flow.sample_uniform_time(k_t, (latents.shape[0],))
        z = jax.random.normal(k_z, x0.shape, jnp.float32)
        lat, mask, tt = self._frame_inputs(cond, flow.interpolate(x0, z, t), t)
        v = self.video(lat, mask, tt, text_emb, text_projected=text_projected)
        # conditioning frames: the exact velocity replaces the prediction (zero loss there).
        loss = flow.masked_mse(v[:, nc:], flow.velocity_target(x0, z))
        return loss, {"video_t_mean": jnp.mean(t)}

    def motion_loss(self, feats: Array, batch: dict, rng: Array, repeats: int,
                    deterministic: bool) -> tuple[Array, dict]:
        """Motion FM loss: features (B, L, Dv), batch state/actions/action_mask/embodiment_id, r repeats."""
        ctx = self.motion.context(jnp.asarray(batch["state"], jnp.float32), feats,
                                  jnp.asarray(batch["embodiment_id"], jnp.int32))
        return self.motion.loss(ctx, jnp.asarray(batch["actions"], jnp.float32), jnp.asarray(batch["action_mask"]),
                                rng, repeats, deterministic)

    def loss(self, batch: dict, prompt_rows: Array, stage: int, rng: Array, repeats: int = 1,
             deterministic: bool = False) -> tuple[Array, dict]:
        """Training loss of ``stage`` (1: video only; 2/3: motion + video) and a metrics dict.

        ``batch``: the data pipeline's dict (``frames`` uint8 (B, F, H, W, 3); stages 2/3 also ``state``,
        ``actions``, ``action_mask``, ``embodiment_id``); ``prompt_rows``: gathered prompt-table rows.
        """
        w = self.cfg.wam
        frames = batch["frames"]
        if frames.ndim != 5 or frames.shape[1] != w.num_frames:
            raise ValueError(f"batch['frames'] must be uint8 (B, F={w.num_frames}, H, W, 3), got {frames.shape}")
        return self.loss_from_latents(self.encode_frames(frames), prompt_rows, batch, stage, rng, repeats,
                                      deterministic)

    def loss_from_latents(self, latents: Array, prompt_rows: Array, batch: dict, stage: int, rng: Array,
                          repeats: int = 1, deterministic: bool = False) -> tuple[Array, dict]:
        """:meth:`loss` after the (frozen) VAE: ``latents`` (B, T, h, w, 16) clean normalised latents."""
        if stage not in (1, 2, 3):
            raise ValueError(f"stage must be 1, 2 or 3, got {stage}")
        w = self.cfg.wam
        k_video, k_feat, k_motion = jax.random.split(rng, 3)
        # the prompts' cross-attention context, projected ONCE for both passes: the 100352 -> 1024
        # projection (and its weight gradient) is a large GEMM per pass
        text_ctx = self.video.project_text(self.text_embeddings(prompt_rows))
        v_loss, metrics = self.video_loss(latents, text_ctx, k_video, text_projected=True)
        metrics["video_loss"] = v_loss
        if stage == 1:
            metrics["loss"] = v_loss
            return v_loss, metrics
        missing = [k for k in MOTION_KEYS if k not in batch]
        if missing:
            raise KeyError(f"stage {stage} batch is missing {missing} (the stage-2/3 loader adds them)")
        feats = self.video_features(latents[:, :w.num_cond_latent_frames], text_ctx, k_feat, text_projected=True)
        if w.detach_video_features:
            feats = jax.lax.stop_gradient(feats)
        m_loss, m_metrics = self.motion_loss(feats, batch, k_motion, repeats, deterministic)
        metrics.update(m_metrics)
        metrics["motion_loss"] = m_loss
        total = w.motion_loss_weight * m_loss + w.video_loss_weight * v_loss
        metrics["loss"] = total
        return total, metrics

    # ------------------------------------------------------------------------------------- init
    def init_from_batch(self, batch: dict, prompt_rows: Array | None = None) -> Array:
        """Touch every submodule once (VAE encode + decode, text, full video pass, motion head)."""
        c = self.cfg
        frames = batch["frames"]
        b = frames.shape[0]
        if prompt_rows is None:
            prompt_rows = dummy_prompt_rows(c, b)
        latents = self.encode_frames(frames)
        self.vae.decode(latents[:, :1])
        text_emb = self.text_embeddings(prompt_rows)
        lat, mask, tt = self._frame_inputs(latents[:, :1], latents[:, 1:], jnp.full((b,), 0.5))
        self.video(lat, mask, tt, text_emb)
        # (during init the hooked call still builds every block, so use the features' shape directly)
        p = c.video.patch_spatial
        n_tok = lat.shape[1] * (lat.shape[2] // p) * (lat.shape[3] // p)
        feats = jnp.zeros((b, n_tok, c.video.model_channels), jnp.float32)
        m = c.motion
        state = batch.get("state", jnp.zeros((b, m.state_dim), jnp.float32))
        eid = batch.get("embodiment_id", jnp.zeros((b,), jnp.int32))
        actions = batch.get("actions", jnp.zeros((b, m.horizon, m.action_dim), jnp.float32))
        return self.motion(actions, jnp.full((b,), 0.5), state, feats, eid)

    def init_all(self, rng: Array, batch: dict, prompt_rows: Array | None = None) -> dict:
        """``{"params": {...}}`` with exactly the top-level keys ``video, vae, text, motion``."""
        k_p, k_d = jax.random.split(rng)
        variables = self.init({"params": k_p, "dropout": k_d}, batch, prompt_rows, method=MotionWAM.init_from_batch)
        return ensure_param_keys(variables)


def ensure_param_keys(variables: dict) -> dict:
    """Add empty subtrees for parameter-free submodules (e.g. the cached-text identity encoder)."""
    params = dict(variables.get("params", {}))
    for k in PARAM_KEYS:
        params.setdefault(k, {})
    unknown = sorted(set(params) - set(PARAM_KEYS))
    if unknown:
        raise ValueError(f"unexpected top-level param keys {unknown}; expected {PARAM_KEYS}")
    return {**variables, "params": params}


def dummy_prompt_rows(cfg: ModelConfig, batch_size: int) -> Array:
    """Zero prompt rows of the table's shape for ``cfg.text.kind`` (builtin: tokens; cache: embeddings)."""
    t = cfg.text
    if t.kind == "builtin":
        return jnp.zeros((batch_size, t.max_tokens), jnp.int32)
    return jnp.zeros((batch_size, t.max_tokens, cfg.video.text_embed_dim), jnp.dtype(cfg.compute_dtype))


def dummy_batch(cfg: ModelConfig, batch_size: int = 1, stage: int = 2, seed: int = 0) -> dict[str, Any]:
    """A random numpy batch of the data pipeline's shapes (for init, tests and benchmarks)."""
    rs = np.random.default_rng(seed)
    w, m = cfg.wam, cfg.motion
    hw = (w.image_size, w.image_size * w.num_views)
    batch: dict[str, Any] = {
        "frames": rs.integers(0, 256, (batch_size, w.num_frames, *hw, 3), dtype=np.uint8),
        "prompt_id": np.zeros((batch_size,), np.int32),
    }
    if stage >= 2:
        batch.update(
            state=rs.uniform(-1, 1, (batch_size, m.state_dim)).astype(np.float32),
            state_mask=np.ones((batch_size, m.state_dim), bool),
            actions=rs.uniform(-1, 1, (batch_size, m.horizon, m.action_dim)).astype(np.float32),
            action_mask=np.ones((batch_size, m.horizon, m.action_dim), bool),
            embodiment_id=np.zeros((batch_size,), np.int32),
        )
    return batch


# ----------------------------------------------------------------------------- inference helpers
def feature_pass_times(cfg: ModelConfig) -> list[float]:
    """Net times of the future latents in each Video-DiT pass of :meth:`MotionWAM.video_features`
    (``feature_sigma`` stepped down over ``wam.future_flow_steps`` passes; the last one is hooked)."""
    w = cfg.wam
    n = w.future_flow_steps
    return [w.feature_sigma * (1.0 - i / n) for i in range(n)]


def serving_time_conditioning(cfg: ModelConfig, params: dict) -> dict:
    """Every input of :meth:`MotionWAM.sample_actions` that depends only on its fixed flow times, computed once.

    The hooked Video-DiT pass always runs at the same per-frame net times (``cond_frame_time`` on the
    conditioning frame, ``feature_sigma`` on the future ones) and the motion sampler at the same Euler
    times, so the timestep embeddings and every block's AdaLN modulation are constants of the params:
    ``{"video": TimeConditioning (blocks 0..hook_block), "motion": MotionDiT.sampler_time_conditioning}``,
    batch 1 (broadcast over any batch). Pass it as ``sample_actions(time_cond=...)``: the same numbers
    (tested), without the per-chunk small fp32 matmuls of the timestep MLPs and AdaLN modulations
    (18 blocks x 3 in the video pass, 4 steps x 17 in the motion head). One-pass regime only.
    """
    from wam_jax.models.video_dit import TimeConditioning

    w = cfg.wam
    if w.future_flow_steps != 1:
        raise ValueError("serving_time_conditioning covers the one-pass regime (wam.future_flow_steps = 1), got "
                         f"{w.future_flow_steps}")
    params = nn.unbox(params)
    t_lat = num_latent_frames(w.num_frames)
    nc = w.num_cond_latent_frames
    times = jnp.asarray([[w.cond_frame_time] * nc + [feature_pass_times(cfg)[-1]] * (t_lat - nc)], jnp.float32)
    video = TimeConditioning(cfg.video, cfg.video.hook_block + 1).apply({"params": params["video"]}, times)
    motion = MotionDiT(cfg.motion, jnp.dtype(cfg.compute_dtype)).apply(
        {"params": params["motion"]}, method=MotionDiT.sampler_time_conditioning)
    return {"video": video, "motion": motion}


def inference_params(params: dict, dtype: Any = jnp.bfloat16) -> dict:
    """Cast every >= 2-d floating param (kernels, tables) to ``dtype`` once, for serving.

    The modules cast kernels to the compute dtype at every call anyway; doing it once saves reading
    fp32 weights per chunk (2x the bytes). 1-d params (norm scales, biases) stay fp32.
    """
    def cast(x):
        if jnp.issubdtype(x.dtype, jnp.floating) and x.ndim >= 2:
            return x.astype(dtype)
        return x

    return jax.tree.map(cast, nn.unbox(params))


def truncate_video_blocks(cfg: ModelConfig, params: dict) -> dict:
    """Serving params for the one-pass regime: keep only Video-DiT blocks 0..hook_block (and no output layer).

    With ``wam.future_flow_steps == 1`` the policy never runs blocks after the hook, but slicing the
    stacked (num_blocks, ...) block params inside the jitted chunk can cost a copy of the kept slices
    per call; slicing once here avoids it. Raises for ``future_flow_steps > 1`` (full passes needed).
    """
    if cfg.wam.future_flow_steps != 1:
        raise ValueError("truncate_video_blocks needs wam.future_flow_steps == 1 (the iterative regime runs "
                         f"full Video-DiT passes), got {cfg.wam.future_flow_steps}")
    params = nn.unbox(params)
    n = cfg.video.hook_block + 1
    video = dict(params["video"])
    video["blocks"] = jax.tree.map(lambda x: x[:n], video["blocks"])
    return {**params, "video": video}


VAE_DECODE_ONLY = ("decoder", "post_quant_conv")  # VAE params only ``WanVAE.decode`` reads


def drop_vae_decoder(params: dict) -> dict:
    """Serving params without the VAE's decoder (a policy only encodes its camera frame): at cosmos2b
    73.3M params (147 MB in bf16) and 108 of the ~470 param arrays that every policy call passes to its
    program (each costs the call's argument handling on the host)."""
    params = nn.unbox(params)
    return {**params, "vae": {k: v for k, v in params["vae"].items() if k not in VAE_DECODE_ONLY}}


def fuse_qkv(params: dict) -> dict:
    """Serving layout: every self-attention's q/k/v projections concatenated into one kernel.

    Video-DiT blocks (stacked ``blocks/layers/self_attn``): ``q_proj, k_proj, v_proj`` (L, D, D) ->
    ``qkv_proj`` (L, D, 3D); Motion-DiT self-attention blocks (odd ``blocks_i/attn``): ``to_q, to_k,
    to_v`` -> ``to_qkv`` (kernel (D, 3D), bias (3D,)). The modules detect the fused kernel: one matmul
    instead of three per self-attention, the same numbers. Cross-attention is left as is.
    """
    from wam_jax.models.motion_dit import cross_attends

    params = nn.unbox(params)

    def cat(parts: list[dict]) -> dict:
        return {k: jnp.concatenate([p[k] for p in parts], axis=-1) for k in parts[0]}

    out = dict(params)
    video = dict(params["video"])
    blocks = dict(video["blocks"])
    layers = dict(blocks["layers"])
    sa = dict(layers["self_attn"])
    if "qkv_proj" not in sa:
        sa["qkv_proj"] = cat([sa.pop("q_proj"), sa.pop("k_proj"), sa.pop("v_proj")])
    layers["self_attn"], blocks["layers"], video["blocks"] = sa, layers, blocks
    out["video"] = video
    motion = dict(params["motion"])
    for name, blk in motion.items():
        attn = blk.get("attn") if isinstance(blk, dict) else None
        if attn is None or "to_qkv" in attn or cross_attends(int(name.rsplit("_", 1)[-1])):
            continue  # not a block (blocks_<i>), already fused, or a cross-attention block
        attn = dict(attn)
        attn["to_qkv"] = cat([attn.pop("to_q"), attn.pop("to_k"), attn.pop("to_v")])
        motion[name] = {**blk, "attn": attn}
    out["motion"] = motion
    return out


def serving_text_kv(cfg: ModelConfig, params: dict, contexts: Array) -> tuple[Array, Array]:
    """Every hooked-pass block's cross-attention K/V of cached text contexts, computed once per prompt.

    ``contexts`` (P, N, crossattn_dim): the prompt rows of a :func:`cached_text_config` model (what
    :func:`cache_text` returns). -> (k, v), each (hook_block + 1, P, N, heads, head_dim) in the compute
    dtype; gather a batch's prompts on axis 1 and pass them as ``sample_actions(text_kv=...)``: the same
    numbers without two text projections + an RMSNorm per block per chunk. Memory: 2 x blocks x N x D
    values per prompt (75.5 MB in bf16 for cosmos2b's 18 blocks x 512 tokens x 2048).
    """
    from wam_jax.models.video_dit import TextKV

    if cfg.video.use_crossattn_projection:
        raise ValueError("serving_text_kv takes the contexts of a cached-text model (wam.cache_text first)")
    dt = jnp.dtype(cfg.compute_dtype)
    return TextKV(cfg.video, dt, cfg.video.hook_block + 1).apply({"params": nn.unbox(params)["video"]}, contexts)


def unrolled_video_config(cfg: ModelConfig) -> ModelConfig:
    """The config whose Video-DiT block scan compiles fully unrolled (``video.scan_unroll``): the same
    numbers and params as ``cfg``, a straight-line program without a per-block device loop (serving)."""
    import dataclasses

    return dataclasses.replace(cfg, video=dataclasses.replace(cfg.video, scan_unroll=cfg.video.num_blocks))


# Batch-1 serving kernels on an accelerator (H100, session 18, chunk_policy medians on one machine: the
# config's cuDNN convs + cuDNN motion attention 11.39 / 11.20 ms, GEMM convs 10.70 / 10.73 / 10.78 ms,
# GEMM convs + XLA motion attention 10.44 / 10.29 ms): cuDNN calls are launched from the host between
# XLA's CUDA graphs, so each one splits a graph and leaves the GPU waiting; GEMMs and XLA fusions are
# captured. The numbers are the same up to float rounding.
SERVING_VAE_CONV_IMPL = "gemm"
SERVING_MOTION_ATTENTION = "xla"


def serving_kernels_config(cfg: ModelConfig, vae_conv_impl: str | None = None,
                           motion_attention: str | None = None) -> ModelConfig:
    """``cfg`` with the VAE conv and Motion-DiT attention kernels chosen for serving: the given ones, or
    (None) :data:`SERVING_VAE_CONV_IMPL` / :data:`SERVING_MOTION_ATTENTION` on accelerators and the
    config's own on CPU (where the cuDNN question does not arise). Params are unchanged."""
    import dataclasses

    from wam_jax.models.vae import CONV_IMPLS
    from wam_jax.nn.attention import ATTENTION_KINDS

    on_cpu = jax.default_backend() == "cpu"
    conv = vae_conv_impl or (cfg.vae.conv_impl if on_cpu else SERVING_VAE_CONV_IMPL)
    attn = motion_attention or (cfg.motion.attention if on_cpu else SERVING_MOTION_ATTENTION)
    if conv not in CONV_IMPLS:
        raise ValueError(f"vae_conv_impl={conv!r}: must be one of {CONV_IMPLS}")
    if attn not in ATTENTION_KINDS:
        raise ValueError(f"motion_attention={attn!r}: must be one of {ATTENTION_KINDS}")
    return dataclasses.replace(cfg, vae=dataclasses.replace(cfg.vae, conv_impl=conv),
                               motion=dataclasses.replace(cfg.motion, attention=attn))


def cached_text_config(cfg: ModelConfig) -> ModelConfig:
    """The config of a model that takes pre-projected text contexts (B, N, crossattn_dim) as prompt rows.

    Used with :func:`cache_text`: the prompt's text embedding and the Video DiT's ``crossattn_proj``
    (100352 -> 1024 + GELU, ~105 GFLOP per 512-token prompt) are computed once per prompt instead of
    once per chunk. Exact: the remaining network is unchanged.
    """
    import dataclasses

    if not cfg.video.use_crossattn_projection:
        return cfg
    return dataclasses.replace(
        cfg,
        text=dataclasses.replace(cfg.text, kind="cosmos_cache"),
        video=dataclasses.replace(cfg.video, use_crossattn_projection=False, text_embed_dim=cfg.video.crossattn_dim),
    )


def cache_text(cfg: ModelConfig, params: dict, prompt_rows: Array) -> tuple[ModelConfig, dict, Array]:
    """Pre-project prompt rows: returns (cached cfg, params without ``video/crossattn_proj``, contexts).

    ``MotionWAM(cached_cfg).apply({"params": cached_params}, frames, state, contexts, ids, rng,
    method=MotionWAM.sample_actions)`` equals the original model's ``sample_actions`` on ``prompt_rows``.
    """
    params = nn.unbox(params)
    if not cfg.video.use_crossattn_projection:
        return cfg, params, MotionWAM(cfg).apply({"params": params}, prompt_rows, method=MotionWAM.text_embeddings)
    dt = jnp.dtype(cfg.compute_dtype)
    emb = MotionWAM(cfg).apply({"params": params}, prompt_rows, method=MotionWAM.text_embeddings)
    proj = params["video"]["crossattn_proj"]
    y = jnp.dot(emb.astype(dt), proj["kernel"].astype(dt), preferred_element_type=dt) + proj["bias"].astype(dt)
    ctx = nn.gelu(y, approximate=False).astype(dt)
    video = {k: v for k, v in params["video"].items() if k != "crossattn_proj"}
    return cached_text_config(cfg), {**params, "video": video, "text": {}}, ctx


def random_init(model: MotionWAM, rng: Array, batch: dict, prompt_rows: Array | None = None,
                dtype: Any = jnp.float32) -> dict:
    """Fast random params of ``model`` (tests, benchmarks): shapes from ``jax.eval_shape`` of
    :meth:`MotionWAM.init_all`, values from a host-side normal pool put on the device leaf by leaf (nothing is compiled).

    Kernels/tables ~ N(0, 1/fan_in) (fan-in excludes the scan ``layers`` axis and the embodiment-slot
    axis) in ``dtype``; norm scales 1; biases 0. Not the training init (use ``init_all`` for that).
    """
    import math

    if prompt_rows is None:
        prompt_rows = dummy_prompt_rows(model.cfg, batch["frames"].shape[0])
    rows_spec = jax.ShapeDtypeStruct(prompt_rows.shape, prompt_rows.dtype)
    shapes = nn.unbox(jax.eval_shape(lambda k, r: model.init_all(k, batch, r), rng, rows_spec))["params"]
    leaves, treedef = jax.tree_util.tree_flatten_with_path(shapes)

    kinds = []  # (kind, std) per leaf
    for path, s in leaves:
        name = jax.tree_util.keystr(path)
        if "norm" in name.lower() and not name.endswith("['kernel']"):
            kinds.append(("ones", 0.0))  # norm scales (also the scanned (L, d) ones)
        elif len(s.shape) >= 2:
            stacked = "['layers']" in name or (name.startswith("['motion']") and len(s.shape) == 3)
            fan_in = 2500 if "pos_embed" in name else math.prod(s.shape[1:-1] if stacked else s.shape[:-1])
            kinds.append(("normal", 1.0 / math.sqrt(fan_in)))
        else:
            kinds.append(("zeros", 0.0))
    # Values: slices of one host-side N(0, 1) pool (rotated per leaf) -> device_put. No XLA compile at
    # all (a jitted generator compiled for minutes at full size; one per shape is ~55 compiles).
    raw = jax.random.key_data(rng) if jnp.issubdtype(rng.dtype, jax.dtypes.prng_key) else rng
    rs = np.random.default_rng(np.asarray(raw).astype(np.uint64).tolist())
    pool = rs.standard_normal(1 << 22, dtype=np.float32)
    np_dtype = np.dtype(jnp.dtype(dtype))
    out = []
    for (_, s), (kind, std) in zip(leaves, kinds, strict=True):
        if kind == "normal":
            n = math.prod(s.shape)
            rot = np.roll(pool, int(rs.integers(0, pool.size)))
            vals = np.resize(rot, n).reshape(s.shape) * np.float32(std)
            out.append(jax.device_put(vals.astype(np_dtype)))
        else:
            out.append(jax.device_put((np.ones if kind == "ones" else np.zeros)(s.shape, np.dtype(s.dtype))))
    params = jax.tree_util.tree_unflatten(treedef, out)
    return ensure_param_keys({"params": params})["params"]


def param_counts(cfg: ModelConfig) -> dict[str, Any]:
    """Parameter counts of the composed model from ``jax.eval_shape`` (no weights materialised).

    Returns ``{"video": n, "vae": n, "text": n, "motion": {...breakdown...}, "trainable": n,
    "trainable_one_slot": n}``; trainable = Video DiT (incl. its text projection) + Motion DiT (all
    embodiment slots) + the built-in text encoder when present (the VAE is frozen; the cached Reason1
    text tower is not part of the model).
    """
    import math

    from wam_jax.models.motion_dit import param_breakdown

    model = MotionWAM(cfg)
    batch = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), dummy_batch(cfg, 1, stage=2))
    rows = dummy_prompt_rows(cfg, 1)
    rows = jax.ShapeDtypeStruct(rows.shape, rows.dtype)
    shapes = nn.unbox(jax.eval_shape(lambda k, b, r: model.init_all(k, b, r), jax.random.PRNGKey(0), batch, rows))
    p = shapes["params"]

    def count(tree) -> int:
        return int(sum(math.prod(x.shape) for x in jax.tree.leaves(tree)))

    motion = param_breakdown(p["motion"], cfg.motion.num_embodiments)
    out: dict[str, Any] = {k: count(p[k]) for k in ("video", "vae", "text")}
    out["video_crossattn_proj"] = count(p["video"].get("crossattn_proj", {}))
    out["motion"] = motion
    out["trainable"] = out["video"] + out["text"] + motion["total"]
    out["trainable_one_slot"] = out["video"] + out["text"] + motion["total_one_slot"]
    return out
