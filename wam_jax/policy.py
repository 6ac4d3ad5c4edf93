"""The MotionWAM policy: load a training checkpoint, infer action chunks, and a pure sample function.

Two ways to use it::

    from wam_jax.policy import load_policy
    policy = load_policy("runs/tiny/stage3/checkpoints/30")          # params, config, stats, prompts
    out = policy.infer({"image": rgb_uint8, "state": raw_state, "prompt": "kick the ball"})
    out["actions"]        # (H, 66) float32, UN-normalised (64 motion-token values + 2 grippers)
    out["motion_tokens"]  # (H, 2, 32) float32, the token values snapped to the FSQ grid k/16
    out["grippers"]       # (H, 2) float32
    out["policy_timing"]  # {"infer_ms", "pack_ms", "compute_ms", "d2h_ms", "batch_size"} (see run_batch)

    # pure JAX (the MJX evaluator uses exactly this; jit- and vmap-able):
    actions = jax.jit(policy.sample_fn)(policy.params, obs_batch, rng)   # (B, H, 66) un-normalised

Observation of :meth:`Policy.infer` (one robot step, unbatched; also the server's request schema):
  * ``image``: uint8 (S, S*V, 3) with S = ``wam.image_size``, V = ``wam.num_views`` (views side by side
    on the width), or (V, S, S, 3). Resize on the robot side (the bandwidth is then minimal).
  * ``state``: the RAW proprio vector as recorded in the dataset's ``observation.state`` column
    (g1_sim: 35 floats); the policy applies the checkpoint's embodiment spec and norm stats, so training
    and serving transforms cannot drift. Callers that already hold the normalised padded model state
    send ``state_normalized`` (state_dim = 64 floats) INSTEAD (both = error).
  * ``prompt``: the task instruction; must be one of the checkpoint's prompt table
    (``policy.prompts``), unknown prompts are rejected (embed new ones with
    ``python -m experiments.embed_prompts``).

``obs_batch`` of :meth:`Policy.sample_fn` (the TEAM contract): ``{"image": uint8 (B, S, S*V, 3),
"state": f32 (B, 64) normalised, "prompt_id": int32 (B,), "embodiment_id": int32 (B,)}``. ``params`` is
:attr:`Policy.params` = ``{"model": model params, "prompts": prompt-table rows (P, ...),
"action_scale": (E, 66), "action_offset": (E, 66)}`` and, as :meth:`Policy.create` builds them,
``"time_cond"`` (the flow-time constants of ``wam.serving_time_conditioning``) and ``"text_kv"`` (every
prompt's cross-attention K/V, ``wam.serving_text_kv``): prompt rows, the per-embodiment affine action
de-normalisation and the constants travel as arrays, so nothing large is baked into the compiled program
and another checkpoint of the same shape reuses the compilation.

This module imports jax/flax and the model, never mujoco, torch or grain.
"""

from __future__ import annotations

import dataclasses
import functools
import threading
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from wam_jax import motion_tokens as mt
from wam_jax.configs import Config
from wam_jax.serving.chunking import ChunkExecutor, ensemble_weights
from wam_jax.serving.packing import PackedLayout
from wam_jax.serving.param_groups import ParamGroups, used_leaves
from wam_jax.serving.protocol import BAD_REQUEST, UNKNOWN_PROMPT, RequestError, check_array, check_prompt

__all__ = ["Policy", "load_policy", "action_affine", "state_transform_jax", "ChunkExecutor", "ensemble_weights", "bucket_size"]


def bucket_size(n: int, max_batch: int) -> int:
    """Device batch size for ``n`` requests: the next power of two, capped at ``max_batch`` (bounded
    number of compilations)."""
    if n < 1 or n > max_batch:
        raise ValueError(f"batch of {n} requests; expected 1..{max_batch}")
    b = 1
    while b < n:
        b *= 2
    return min(b, max_batch)


def _sample(model_cfg, params: dict, obs_batch: dict, rng: jax.Array) -> jax.Array:
    """The body of :meth:`Policy.sample_fn` (pure; ``model_cfg`` is static)."""
    from wam_jax.models.wam import MotionWAM

    eid = jnp.asarray(obs_batch["embodiment_id"], jnp.int32)
    rows = jnp.take(params["prompts"], jnp.asarray(obs_batch["prompt_id"], jnp.int32), axis=0)
    text_kv = params.get("text_kv")
    if text_kv is not None:  # (blocks, P, N, heads, hd) -> this batch's prompts (blocks, B, N, heads, hd)
        text_kv = tuple(jnp.take(a, jnp.asarray(obs_batch["prompt_id"], jnp.int32), axis=1) for a in text_kv)
    x = MotionWAM(model_cfg).apply({"params": params["model"]}, obs_batch["image"],
                                   jnp.asarray(obs_batch["state"], jnp.float32), rows, eid, rng,
                                   time_cond=params.get("time_cond"), text_kv=text_kv,
                                   method=MotionWAM.sample_actions)
    scale = jnp.take(params["action_scale"], eid, axis=0)[:, None, :]
    offset = jnp.take(params["action_offset"], eid, axis=0)[:, None, :]
    return x.astype(jnp.float32) * scale + offset


@functools.lru_cache(maxsize=16)
def _jitted_sample(model_cfg):
    """One jitted sample function per (hashable, frozen) inference ModelConfig."""
    return jax.jit(functools.partial(_sample, model_cfg))


@functools.lru_cache(maxsize=64)  # built once per shape: run_batch asks for it on every call
def request_layout(image_shape: tuple[int, ...], state_dim: int, batch: int) -> PackedLayout:
    """The byte layout of one device call's inputs (``run_batch``): the ``sample_fn`` observation keys
    for ``batch`` rows plus the raw key (2,) uint32."""
    return PackedLayout.of({"image": ((batch, *image_shape), np.uint8), "state": ((batch, state_dim), np.float32),
                            "prompt_id": ((batch,), np.int32), "embodiment_id": ((batch,), np.int32),
                            "rng": ((2,), np.uint32)})


# Where ``Policy.run_batch`` keeps a call's request buffer and result (``Policy.host_transfer``). In
# "device" mode the packed numpy buffer goes straight into the jitted call, whose C++ dispatch copies it
# (an explicit ``jax.device_put`` first cost ~0.2 ms more per call on an H200 host: bench_policy's
# trivial-program ``transfer`` rows):
#   "device": the call copies the request to device memory; the result is fetched from device memory
#     afterwards (two PJRT transfers around the program, each with its fixed staging / event cost);
#   "pinned_host": the request is put in pinned (page-locked) host memory first, the program copies it
#     to the device itself and writes its result back to pinned host memory (both copies inside it);
#   "pinned_out": the request as in "device" (the numpy buffer into the call), the result written by
#     the program to pinned host memory. Session 21 (H200): "pinned_host" saved 0.50 ms of the result
#     fetch (d2h 0.55 -> 0.05 ms) and paid 0.52 ms more for its request's device_put (pack 0.07 -> 0.59
#     ms); this mode keeps the saving without the cost. Session 24 (H100, 100 calls of each in
#     alternating rounds): Policy.infer 11.56 ms against 12.02 ms in "device" (d2h 0.065 against 0.686
#     ms, compute the same). The default until session 28.
#   "pinned_view": the "pinned_host" program on ONE persistent pinned-host request buffer per batch
#     size, which the host rewrites in place through a numpy view of its memory (``PinnedRequest``):
#     no transfer call at all before the program, which copies the request itself, from the same
#     address every call. Session 28 (H100, experiments/device/check_request_address.py, 60 calls each
#     in interleaved rounds): the call took 10.31 ms against 10.61 ms with the numpy request
#     ("pinned_out") and 10.14 ms with a request already on the device (the floor); identical chunks.
#     bench_policy, both modes in alternating rounds on one H100: Policy.infer 10.81 against 11.10 ms
#     (a slow host; 9.00 ms on a fast one).
#     The default (DEFAULT_HOST_TRANSFER).
HOST_TRANSFERS = ("device", "pinned_host", "pinned_out", "pinned_view")
DEFAULT_HOST_TRANSFER = "pinned_view"


def _sample_packed(model_cfg, layout: PackedLayout, to_device, params: dict, packed: jax.Array) -> jax.Array:
    """:func:`_sample` on one packed input buffer (see ``wam_jax.serving.packing``); ``to_device``: a
    sharding to move the buffer to first (it arrives in host memory), or None.

    -> (B, H, action_dim + 64): the actions, then their 64 motion-token values rounded to the FSQ grid
    (``motion_tokens.quantize``, exact) so the host only slices the result."""
    if to_device is not None:
        packed = jax.device_put(packed, to_device)
    obs = layout.unpack(packed)
    rng = obs.pop("rng")
    actions = _sample(model_cfg, params, obs, rng)
    return jnp.concatenate([actions, mt.quantize(actions[..., mt.TOKEN_SLICE])], axis=-1)


def host_transfer_shardings(host_transfer: str, device=None):
    """``(request sharding, sharding inside the program, result sharding)`` for ``host_transfer``
    (HOST_TRANSFERS) on ``device`` (default the first); ``(None, None, None)`` for "device" (the
    request and result stay where jit puts them: device memory)."""
    if host_transfer not in HOST_TRANSFERS:
        raise ValueError(f"host_transfer must be one of {HOST_TRANSFERS}, got {host_transfer!r}")
    if host_transfer == "device":
        return None, None, None
    d = device or jax.devices()[0]
    host = jax.sharding.SingleDeviceSharding(d, memory_kind="pinned_host")
    if host_transfer == "pinned_out":
        return None, None, host
    on_device = jax.sharding.SingleDeviceSharding(d, memory_kind="device")
    if host_transfer == "pinned_view":  # the request already in pinned memory (PinnedRequest): no put per call
        return None, on_device, host
    return host, on_device, host


class PinnedRequest:
    """One persistent request buffer in pinned host memory and a writable numpy view of its bytes
    (``Policy`` mode "pinned_view"): the host packs each request straight into :attr:`view`, and the
    program reads :attr:`array`, copying it to the device itself.

    Writing behind a jax array's back is safe here only because ``Policy.run_batch`` writes under its
    device lock and blocks until the previous call's result is ready (the program has read its request);
    nothing converts :attr:`array` to numpy (jax caches such a copy). The view is checked once at
    construction to alias the array's memory; if the runtime copied the buffer instead, it raises.
    """

    def __init__(self, nbytes: int, sharding):
        import ctypes

        self.array = jax.block_until_ready(jax.device_put(np.zeros((nbytes,), np.uint8), sharding))
        kind = getattr(self.array.sharding, "memory_kind", None)
        if kind != "pinned_host":
            raise RuntimeError(f"host_transfer='pinned_view': the request buffer landed in {kind!r} memory, not "
                               "'pinned_host', on this backend; use host_transfer='pinned_out'")
        try:
            address = self.array.unsafe_buffer_pointer()
        except Exception as e:  # noqa: BLE001 - re-raised with the fix
            raise RuntimeError("host_transfer='pinned_view': this runtime gives no host address for a pinned "
                               f"buffer ({e}); use host_transfer='pinned_out'") from e
        self.view = np.ctypeslib.as_array((ctypes.c_uint8 * nbytes).from_address(address))
        probe = (np.arange(nbytes, dtype=np.int64) * 7 + 3).astype(np.uint8)
        self.view[:] = probe
        if not np.array_equal(np.asarray(self.array), probe):  # the one conversion, before any call
            raise RuntimeError("host_transfer='pinned_view': writes through the view do not reach the pinned "
                               "buffer on this runtime; use host_transfer='pinned_out'")
        self.view[:] = 0


def _sample_grouped(model_cfg, layout: PackedLayout, to_device, groups: ParamGroups, arrays, packed):
    """:func:`_sample_packed` with the params as :class:`ParamGroups` arrays."""
    return _sample_packed(model_cfg, layout, to_device, groups.unpack(arrays), packed)


@functools.lru_cache(maxsize=32)
def _jitted_sample_packed(model_cfg, layout: PackedLayout, host_transfer: str = "device",
                          groups: ParamGroups | None = None):
    """One jitted packed-input sample function per (inference ModelConfig, request layout, host transfer,
    param grouping); with ``groups`` it takes ``groups.pack(params)`` instead of the params tree."""
    _, on_device, result = host_transfer_shardings(host_transfer)
    if groups is None:
        fn = functools.partial(_sample_packed, model_cfg, layout, on_device)
    else:
        fn = functools.partial(_sample_grouped, model_cfg, layout, on_device, groups)
    return jax.jit(fn) if result is None else jax.jit(fn, out_shardings=result)


@dataclasses.dataclass(frozen=True)
class _Prepared:
    """One validated observation, host numpy, ready to stack."""

    image: np.ndarray  # uint8 (S, S*V, 3)
    state: np.ndarray  # f32 (state_dim,) normalised
    prompt_id: int
    embodiment_id: int


class Policy:
    """A MotionWAM policy with its params, config, prompt table and embodiment transforms.

    Build it with :func:`load_policy` (from a checkpoint) or :meth:`Policy.create` (from params in
    memory, e.g. a random init for benchmarks).

    Args:
      cfg: the resolved training config.
      params: the ``sample_fn`` params (see module docstring); leaves may be numpy or device arrays.
      prompts: the prompt strings, row ``i`` of ``params["prompts"]`` belongs to ``prompts[i]``.
      embodiment_id: slot of the embodiment this policy serves (``infer``).
      state_fn: raw state (raw_dim,) -> normalised model state (state_dim,) (numpy), or None when only
        ``state_normalized`` is accepted.
      state_fn_jax: the same transform in jnp (for :meth:`sample_fn_raw`), or None.
      raw_state_dim: length of the raw state vector ``state_fn`` expects.
      max_batch: most observations per device call (server batching); batches are padded to powers of 2.
      seed: seed of the policy's own PRNG stream (call i uses the raw key [seed, i]).
      metadata: extra entries for :attr:`metadata` (sent to WebSocket clients on connect).
      model_cfg: the ModelConfig that ``params["model"]`` belongs to (default ``cfg.model``;
        :meth:`create` passes the cached-text config).
      host_transfer: where a call's request and result live (``HOST_TRANSFERS``; see there): "device"
        (copied around the program), "pinned_host" (copied by the program), "pinned_out" (only the
        result copied by the program, 0.46 ms less per call than "device" on an H100) or "pinned_view"
        (the default: "pinned_host" on one persistent request buffer written in place, another 0.28 ms
        less on an H100). The same numbers; only the fixed cost per call differs. May be changed between calls (each mode compiles
        once).
      group_params: pass :meth:`run_batch`'s device call the params as ``ParamGroups`` arrays (same-shape
        leaves stacked, unread leaves dropped; ``wam_jax.serving.param_groups``) instead of the ~470
        arrays of the tree: the same function with less host work per call (~2 us per argument array on
        an H100 host; session 25: ``infer`` 10.69 against 11.39 ms). Bit-identical on CPU; on a GPU the
        differently compiled program may round bf16 differently (0.027 max on random weights). Costs one
        extra copy of the small leaves; :meth:`sample_fn` users keep the tree (:attr:`params`).
      spin_wait: wait for each call's result by polling it (one CPU core busy during the ~10 ms call)
        instead of sleeping on its completion event. The question it answers: the host parts of a call
        (validation, packing, the result's copy, ~20-40 us of work on an idle CPU) took 0.5-0.7 ms on the
        H100 hosts, as if the core slowed down while the thread slept. Measured (session 28, H100):
        8.92 against 9.00 ms per call, so it stays off by default.
    """

    def __init__(self, cfg: Config, params: dict, prompts: Sequence[str], *, embodiment_id: int = 0,
                 state_fn=None, state_fn_jax=None, raw_state_dim: int | None = None, max_batch: int = 8,
                 seed: int = 0, metadata: dict | None = None, model_cfg=None,
                 host_transfer: str = DEFAULT_HOST_TRANSFER, group_params: bool = True, spin_wait: bool = False):
        from wam_jax.models.wam import MotionWAM

        missing = {"model", "prompts", "action_scale", "action_offset"} - set(params)
        if missing:
            raise ValueError(f"policy params are missing {sorted(missing)}; build them with Policy.create "
                             "or load_policy")
        m = cfg.model.motion
        if not 0 <= embodiment_id < m.num_embodiments:
            raise ValueError(f"embodiment_id {embodiment_id} outside [0, {m.num_embodiments}) "
                             "(model.motion.num_embodiments)")
        if len(prompts) != int(np.shape(params["prompts"])[0]):
            raise ValueError(f"{len(prompts)} prompts but the prompt table has {np.shape(params['prompts'])[0]} rows")
        self.cfg = cfg
        self.model_cfg = model_cfg or cfg.model  # the inference model (e.g. with cached text contexts)
        self.model = MotionWAM(self.model_cfg)
        self.prompts = tuple(prompts)
        self._prompt_index = {p: i for i, p in enumerate(self.prompts)}
        self.embodiment_id = int(embodiment_id)
        self.state_fn = state_fn
        self.state_fn_jax = state_fn_jax
        self.raw_state_dim = raw_state_dim
        self.max_batch = int(max_batch)
        w = cfg.model.wam
        self.image_shape = (w.image_size, w.image_size * w.num_views, 3)
        self.horizon, self.action_dim, self.state_dim = m.horizon, m.action_dim, m.state_dim
        self.group_params = bool(group_params)
        self.spin_wait = bool(spin_wait)
        self.params = params  # device_put by the setter, which also drops the grouped copy
        # the per-call key is made on the host (a raw threefry key [seed, call counter]): no device
        # dispatch of its own before each chunk
        self._seed = np.uint32(seed & 0xFFFFFFFF)
        self._calls = 0
        # shared by every Policy of the same inference ModelConfig (params are arguments): a second
        # checkpoint of the same shape, or a second Policy object, reuses the compiled programs
        self.jit_sample_fn = _jitted_sample(self.model_cfg)
        self._device_lock = threading.Lock()  # one device call at a time, whoever calls (never interleaved)
        self._extra_metadata = dict(metadata or {})
        self.host_transfer = host_transfer  # validated by the setter

    @property
    def params(self) -> dict:
        """The :meth:`sample_fn` params (device arrays). Assigning new ones (e.g. another checkpoint of
        the same shapes) re-groups them at the next call."""
        return self._params

    @params.setter
    def params(self, params: dict) -> None:
        self._params = jax.device_put(params)
        self._grouped = None  # (ParamGroups, arrays) for run_batch, rebuilt from these params when needed
        # run_batch's (layout, jitted fn, call params) per (batch, host_transfer, group_params): looked up
        # by a small tuple, not through the lru_caches keyed on the config, layout and ParamGroups, whose
        # hashing cost ~0.1-0.2 ms per call (bench_policy "pre", H100 host and dev CPU)
        self._call_cache = {}

    def _call_params(self, layout: PackedLayout):
        """``(groups, arrays)`` for :meth:`run_batch`'s device call: with ``group_params``, the params as
        :class:`ParamGroups` arrays (built once per params; ~470 argument arrays -> far fewer), else
        ``(None, params)``."""
        if not self.group_params:
            return None, self._params
        if self._grouped is None:
            on_device = host_transfer_shardings(self.host_transfer)[1]
            fn = functools.partial(_sample_packed, self.model_cfg, layout, on_device)
            packed = jax.ShapeDtypeStruct((layout.nbytes,), jnp.uint8)
            groups = ParamGroups.of(self._params, used=used_leaves(fn, self._params, packed))
            self._grouped = (groups, groups.pack(self._params))
        return self._grouped

    def _call_for(self, batch: int):
        """``(request layout, jitted fn, its params argument, PinnedRequest or None)`` of a ``batch``-row
        device call (the PinnedRequest in mode "pinned_view")."""
        key = (batch, self._host_transfer, self.group_params)
        hit = self._call_cache.get(key)
        if hit is None:
            layout = request_layout(self.image_shape, self.state_dim, batch)
            groups, call_params = self._call_params(layout)
            fn = _jitted_sample_packed(self.model_cfg, layout, self._host_transfer, groups)
            staged = None
            if self._host_transfer == "pinned_view":  # one persistent request in pinned host memory
                staged = PinnedRequest(layout.nbytes, host_transfer_shardings("pinned_host")[0])
            hit = self._call_cache[key] = (layout, fn, call_params, staged)
        return hit

    @property
    def host_transfer(self) -> str:
        """Where :meth:`run_batch` keeps the request and result (``HOST_TRANSFERS``)."""
        return self._host_transfer

    @host_transfer.setter
    def host_transfer(self, mode: str) -> None:
        # raises for an unknown mode; the request's sharding is built once here, not on every call
        self._request_sharding = host_transfer_shardings(mode)[0]
        self._host_transfer = mode

    # ----------------------------------------------------------------------------- construction
    @classmethod
    def create(cls, cfg: Config, model_params: dict, prompts: Sequence[str], prompt_rows, *,
               action_scale=None, action_offset=None, cache_text: bool = True,
               weights_dtype: str | None = "compute", unroll_blocks: bool | None = None,
               precompute_time_cond: bool = True, fuse_projections: bool = True,
               text_kv_max_bytes: int = 2 << 30, vae_conv_impl: str | None = None,
               motion_attention: str | None = None, **kw) -> Policy:
        """From model params in memory (training layout, top-level ``video/vae/text/motion``).

        Args:
          prompt_rows: the prompt table rows (P, ...) as stored in the checkpoint.
          action_scale, action_offset: (E, action_dim), raw = normalised * scale + offset per embodiment
            slot (default identity: the model's normalised actions are returned as-is).
          cache_text: run the text encoder + the Video DiT's text projection once per prompt now
            (``wam.cache_text``, exact) instead of once per chunk; ``params["prompts"]`` then holds the
            projected contexts (P, N, crossattn_dim).
          weights_dtype: ``"compute"`` casts >= 2-d float params to ``model.compute_dtype`` once
            (``wam.inference_params``; no-op for fp32 compute), None keeps fp32 master weights.
          unroll_blocks: compile the Video-DiT block scan fully unrolled (``video.scan_unroll``): the
            same numbers as the rolled loop, without its per-block loop overhead at batch-1 latency
            (1.1 ms of 12.2 per chunk on an H100). None (default) = on accelerators only: on CPU the
            loop costs nothing measurable and unrolling only lengthens the compile.
          precompute_time_cond: compute the flow-time constants (timestep embeddings, every block's
            AdaLN modulation; ``wam.serving_time_conditioning``) once now instead of in every chunk:
            the same numbers. One-pass regime (``wam.future_flow_steps == 1``) only; ignored otherwise.
          fuse_projections: concatenate each self-attention's q/k/v kernels into one (``wam.fuse_qkv``):
            one matmul instead of three, the same numbers.
          vae_conv_impl, motion_attention: the VAE's conv kernels ("lax" = cuDNN convs, "gemm") and the
            Motion DiT's attention ("xla", "cudnn", "auto"); None = ``wam.serving_kernels_config``'s
            choice: on accelerators "gemm" and "xla" (captured in XLA's CUDA graphs; 0.9 ms less per
            chunk on an H100), on CPU the config's. The same numbers up to float rounding.
          text_kv_max_bytes: with ``cache_text`` in the one-pass regime, also cache every prompt's
            cross-attention K/V in each hooked block (``wam.serving_text_kv``; same numbers, 75.5 MB per
            prompt at cosmos2b) when the whole table fits in this many bytes; 0 turns it off. A larger
            table is not cached (a warning says so): only the speed differs.
        """
        from flax import linen as nn

        from wam_jax.models import wam

        m = cfg.model.motion
        shape = (m.num_embodiments, m.action_dim)
        tree = nn.meta.unbox(model_params["params"] if "params" in model_params else model_params)
        model_cfg = cfg.model
        if cache_text:
            model_cfg, tree, prompt_rows = wam.cache_text(cfg.model, tree, jnp.asarray(prompt_rows))
        if model_cfg.wam.future_flow_steps == 1:
            # the one-pass regime never runs Video-DiT blocks after the hook: keep blocks 0..hook_block
            # only (exact; less memory, and no per-call slice of the stacked block params)
            tree = wam.truncate_video_blocks(model_cfg, tree)
        tree = wam.drop_vae_decoder(tree)  # exact: sampling never decodes
        if unroll_blocks is None:
            unroll_blocks = jax.default_backend() != "cpu"
        if unroll_blocks:
            model_cfg = wam.unrolled_video_config(model_cfg)
        model_cfg = wam.serving_kernels_config(model_cfg, vae_conv_impl, motion_attention)
        if fuse_projections:
            tree = wam.fuse_qkv(tree)
        if weights_dtype == "compute":
            tree = wam.inference_params(tree, jnp.dtype(cfg.model.compute_dtype))
        elif weights_dtype is not None:
            raise ValueError(f"weights_dtype must be 'compute' or None, got {weights_dtype!r}")
        text_kv = None
        if cache_text and text_kv_max_bytes > 0 and model_cfg.wam.future_flow_steps == 1:
            v = model_cfg.video
            n_bytes = (2 * (v.hook_block + 1) * int(np.prod(np.shape(prompt_rows)[:2])) * v.model_channels
                       * jnp.dtype(cfg.model.compute_dtype).itemsize)
            if n_bytes <= text_kv_max_bytes:
                text_kv = wam.serving_text_kv(model_cfg, tree, jnp.asarray(prompt_rows))
            else:
                import warnings

                warnings.warn(f"Policy.create: the cross-attention K/V of {len(prompts)} prompts would take "
                              f"{n_bytes / 2**30:.1f} GiB > text_kv_max_bytes; projecting them per chunk instead",
                              stacklevel=2)
        params = {
            "model": tree,
            "prompts": prompt_rows,
            **({"text_kv": text_kv} if text_kv is not None else {}),
            **({"time_cond": wam.serving_time_conditioning(model_cfg, tree)}
               if precompute_time_cond and model_cfg.wam.future_flow_steps == 1 else {}),
            "action_scale": np.ones(shape, np.float32) if action_scale is None else np.asarray(action_scale, np.float32),
            "action_offset": np.zeros(shape, np.float32) if action_offset is None else np.asarray(action_offset, np.float32),
        }
        for k in ("action_scale", "action_offset"):
            if params[k].shape != shape:
                raise ValueError(f"{k} must have shape {shape} (num_embodiments, action_dim), got {params[k].shape}")
        return cls(cfg, params, prompts, model_cfg=model_cfg, **kw)

    # ---------------------------------------------------------------------------------- pure path
    def sample_fn(self, params: dict, obs_batch: dict, rng: jax.Array) -> jax.Array:
        """Pure: (params, obs_batch, rng) -> un-normalised action chunks (B, H, action_dim) float32.

        jit- and vmap-able; ``obs_batch`` keys ``image`` uint8 (B, S, S*V, 3), ``state`` f32 (B, 64)
        normalised, ``prompt_id`` int32 (B,), ``embodiment_id`` int32 (B,).
        """
        return _sample(self.model_cfg, params, obs_batch, rng)

    def single_fn(self, params: dict, obs: dict, rng: jax.Array) -> jax.Array:
        """Unbatched variant ``(params, obs, rng) -> (H, action_dim)`` (the SIM rollout's policy
        signature; vmap it over envs, or call :meth:`sample_fn` on the whole batch)."""
        batched = jax.tree.map(lambda a: jnp.asarray(a)[None], obs)
        return self.sample_fn(params, batched, rng)[0]

    def sample_fn_raw(self, params: dict, obs_batch: dict, rng: jax.Array) -> jax.Array:
        """:meth:`sample_fn` for a simulator that observes RAW proprio: ``obs_batch["state"]`` is
        (B, raw_state_dim) in the dataset's ``observation.state`` layout, normalised on device with the
        checkpoint's stats; ``embodiment_id`` defaults to the policy's. Pure; jit/vmap-able."""
        if self.state_fn_jax is None:
            raise ValueError("this policy has no on-device raw-state transform (multi-column embodiment); "
                             "normalise the state yourself and call sample_fn")
        state = self.state_fn_jax(obs_batch["state"])
        eid = obs_batch.get("embodiment_id")
        if eid is None:
            eid = jnp.full(state.shape[:1], self.embodiment_id, jnp.int32)
        return self.sample_fn(params, {**obs_batch, "state": state, "embodiment_id": eid}, rng)

    def env_policy_fn(self, prompt: str):
        """The pure per-env policy of ``envs.rollout`` for one task prompt: ``(params, obs, rng) -> (H, 66)``
        with ``obs["image"]`` uint8 (S, S*V, 3) and ``obs["proprio"]`` the raw proprio (raw_state_dim,)
        (the rollout vmaps it over envs; XLA batches the envs of a micro-batch into one model call)."""
        pid = self.prompt_id(prompt)
        if self.state_fn_jax is None:
            raise ValueError("env_policy_fn needs an on-device raw-state transform (single-column embodiment)")

        def fn(params, obs, rng):
            image = jnp.asarray(obs["image"])
            if tuple(image.shape) != self.image_shape:
                raise ValueError(f"env image has shape {tuple(image.shape)} but the policy expects "
                                 f"{self.image_shape}: set eval.render_size to model.wam.image_size")
            batched = {"image": image[None], "state": jnp.asarray(obs["proprio"])[None],
                       "prompt_id": jnp.full((1,), pid, jnp.int32)}
            return self.sample_fn_raw(params, batched, rng)[0]

        return fn

    # ------------------------------------------------------------------------------ host path
    @property
    def metadata(self) -> dict:
        return {
            "policy": "MotionWAM",
            "config": self.cfg.name,
            "action_horizon": self.horizon,
            "action_dim": self.action_dim,
            "image_shape": list(self.image_shape),
            "num_views": self.cfg.model.wam.num_views,
            "state_dim": self.state_dim,
            "raw_state_dim": self.raw_state_dim,
            "embodiment_id": self.embodiment_id,
            "prompts": list(self.prompts),
            "control_hz": 50,
            "obs_keys": {"image": "uint8 (S, S*V, 3)", "state": "float raw (raw_state_dim,)",
                         "state_normalized": "float (state_dim,) instead of state", "prompt": "str"},
            **self._extra_metadata,
        }

    def prompt_id(self, prompt: str) -> int:
        try:
            return self._prompt_index[prompt]
        except KeyError:
            raise RequestError(
                UNKNOWN_PROMPT, f"unknown prompt {prompt!r}: this checkpoint knows {len(self.prompts)} prompts "
                f"({list(self.prompts)[:8]}{' ...' if len(self.prompts) > 8 else ''}); embed new prompts with "
                "`python -m experiments.embed_prompts` and retrain/re-export the checkpoint"
            ) from None

    def prepare(self, obs: dict) -> _Prepared:
        """Validate one observation and apply the host-side transforms (raises ``RequestError``)."""
        if not isinstance(obs, dict):
            raise RequestError(BAD_REQUEST, f"observation must be a dict, got {type(obs).__name__}")
        s, w, _ = self.image_shape
        v = self.cfg.model.wam.num_views
        img = obs.get("image")
        if isinstance(img, np.ndarray) and v > 1 and img.ndim == 4:
            img = check_array(obs, "image", (v, s, s, 3), "u", what="uint8 views")
            img = np.concatenate(list(img), axis=1)
        else:
            img = check_array(obs, "image", self.image_shape, "u", what=f"uint8 RGB, resize to {s}x{w} on the robot")
        if img.dtype != np.uint8:
            raise RequestError(BAD_REQUEST, f"observation['image'] must be uint8, got {img.dtype}")
        if ("state" in obs) == ("state_normalized" in obs):
            raise RequestError(BAD_REQUEST, "send exactly one of 'state' (raw proprio, "
                               f"{self.raw_state_dim} floats) or 'state_normalized' ({self.state_dim} floats)")
        if "state" in obs:
            if self.state_fn is None:
                raise RequestError(BAD_REQUEST, "this policy has no raw-state transform; send 'state_normalized'")
            raw = check_array(obs, "state", (self.raw_state_dim,), "f", what="raw proprio, dataset layout")
            state = np.asarray(self.state_fn(raw.astype(np.float32)), np.float32)
        else:
            state = check_array(obs, "state_normalized", (self.state_dim,), "f", what="normalised model state")
        if not np.all(np.isfinite(state)):
            raise RequestError(BAD_REQUEST, "state contains NaN or inf")
        pid = self.prompt_id(check_prompt(obs))
        return _Prepared(np.ascontiguousarray(img), state.astype(np.float32), pid, self.embodiment_id)

    def _next_rng(self) -> np.ndarray:
        self._calls += 1
        return np.asarray([self._seed, self._calls & 0xFFFFFFFF], np.uint32)

    def run_batch(self, items: Sequence[_Prepared]) -> list[dict]:
        """Run prepared observations as ONE device call (padded to a power of two); blocks until the
        results are on the host. Returns one output dict per item (see :meth:`infer`).

        ``policy_timing``: ``infer_ms`` the whole call (from packing to host numpy); ``pre_ms`` the host
        work before it (stacking the rows, finding the compiled program); ``pack_ms`` packing the request's arrays and key
        into one buffer (``request_layout``; with ``host_transfer="pinned_host"`` also its copy into
        pinned host memory); ``compute_ms`` the jitted call until its result is ready
        (the request's copy, the dispatch and the program); ``d2h_ms`` the result to host numpy (its copy
        is started as soon as the result exists; with ``host_transfer`` "pinned_host", "pinned_out" or "pinned_view"
        the program wrote it to host memory already).
        """
        t_start = time.perf_counter()
        n = len(items)
        b = bucket_size(n, self.max_batch)
        pad = [items[-1]] * (b - n)
        rows = list(items) + pad
        one = b == 1  # a view instead of np.stack's copy (~30 us each on the H100 host)
        host = {
            "image": rows[0].image[None] if one else np.stack([r.image for r in rows]),
            "state": rows[0].state[None] if one else np.stack([r.state for r in rows]),
            "prompt_id": np.asarray([r.prompt_id for r in rows], np.int32),
            "embodiment_id": np.asarray([r.embodiment_id for r in rows], np.int32),
        }
        layout, fn, call_params, staged = self._call_for(b)
        with self._device_lock:
            t0 = time.perf_counter()
            # ONE buffer for the whole request (each array would be a transfer of its own)
            if staged is not None:  # "pinned_view": into the persistent pinned buffer (the last call is done)
                packed = staged.array
                layout.pack_into(staged.view, {**host, "rng": self._next_rng()})
            else:
                packed = layout.pack({**host, "rng": self._next_rng()})
            if self._request_sharding is not None:
                # into pinned host memory here, not through a pinned_host in_sharding: on an H200 a numpy
                # argument of such a jit reached the program in device memory after the first call
                # (jax's fast path) and the program rejected it
                packed = jax.device_put(packed, self._request_sharding)
            t1 = time.perf_counter()
            out = fn(call_params, packed)
            if self._host_transfer == "device":  # start the fetch as soon as the result exists; the
                out.copy_to_host_async()  # other modes' programs write it to pinned host memory
            if self.spin_wait:  # poll instead of sleeping on the event (sleep(0) lets other threads run)
                while not out.is_ready():
                    time.sleep(0)
            out = jax.block_until_ready(out)  # (raises a failed program's error)
            t2 = time.perf_counter()
            result = np.array(out)[:n]  # one writable host copy; the outputs are views of it
            t3 = time.perf_counter()
        timing = {"infer_ms": (t3 - t0) * 1e3, "pack_ms": (t1 - t0) * 1e3, "compute_ms": (t2 - t1) * 1e3,
                  "d2h_ms": (t3 - t2) * 1e3, "pre_ms": (t0 - t_start) * 1e3, "batch_size": b}
        return [self._outputs(r, timing) for r in result]

    def _outputs(self, row: np.ndarray, timing: dict) -> dict:
        """One row (H, action_dim + 64) of the device result (:func:`_sample_packed`) -> the output dict."""
        actions = row[:, : self.action_dim]
        return {
            "actions": actions,
            "motion_tokens": row[:, self.action_dim:].reshape(self.horizon, mt.NUM_TOKENS, mt.TOKEN_DIM),
            "grippers": actions[:, mt.GRIPPER_SLICE],
            "policy_timing": dict(timing),
        }

    def infer(self, obs: dict) -> dict:
        """One observation -> ``{"actions" (H, 66), "motion_tokens" (H, 2, 32), "grippers" (H, 2),
        "policy_timing"}`` (un-normalised; see the module docstring for the observation keys)."""
        return self.run_batch([self.prepare(obs)])[0]

    def infer_batch(self, obs_list: Sequence[dict]) -> list[dict]:
        """Several observations, run in device batches of at most ``max_batch``."""
        prepared = [self.prepare(o) for o in obs_list]
        out: list[dict] = []
        for i in range(0, len(prepared), self.max_batch):
            out += self.run_batch(prepared[i: i + self.max_batch])
        return out

    def warmup(self, batch_sizes: Sequence[int] | None = None) -> dict[int, float]:
        """Compile the device batch sizes ahead of the first request; returns {batch: seconds}."""
        sizes = batch_sizes or sorted({bucket_size(n, self.max_batch) for n in range(1, self.max_batch + 1)})
        item = _Prepared(np.zeros(self.image_shape, np.uint8), np.zeros((self.state_dim,), np.float32), 0,
                         self.embodiment_id)
        times = {}
        for b in sizes:
            t = time.perf_counter()
            self.run_batch([item] * b)
            times[b] = time.perf_counter() - t
        return times

    def chunk_executor(self, exec_steps: int, **kw) -> ChunkExecutor:
        """A per-control-step policy executing ``exec_steps`` of each chunk (see ``ChunkExecutor``)."""
        return ChunkExecutor(self.infer, exec_steps, **kw)


def state_transform_host(spec, stats: dict):
    """The data pipeline's ``spec.normalize_state`` for a single-column spec as a host function with the
    stats parsed once: raw (..., raw_dim) -> normalised padded (..., state_dim) f32 (``Policy.state_fn``)."""
    if len(spec.state_keys) != 1:
        raise ValueError(f"embodiment {spec.name}: raw state comes from {len(spec.state_keys)} columns "
                         f"{spec.state_keys}; Policy.state_fn takes one raw vector")
    key, normalize = spec.state_keys[0], spec.state_normalizer(stats)
    return lambda raw: normalize({key: raw})


def state_transform_jax(spec, stats: dict):
    """Pure jnp twin of ``spec.normalize_state`` for a single-column spec: raw (..., raw_dim) ->
    normalised padded (..., state_dim) f32 (sincos / min_max / q01_q99 / none, constant dims -> 0).
    Used on device by :meth:`Policy.sample_fn_raw` (the MJX loop observes raw proprio)."""
    if len(spec.state_keys) != 1:
        raise ValueError(f"embodiment {spec.name}: raw state comes from {len(spec.state_keys)} columns "
                         f"{spec.state_keys}; the on-device transform supports one column")
    key = spec.state_keys[0]
    consts = []
    for p in spec.state:
        if p.norm in ("min_max", "q01_q99"):
            s = stats[key]
            get = (lambda k, s=s: np.asarray(s[k] if isinstance(s, dict) else getattr(s, k), np.float32).reshape(-1))
            lo_k, hi_k = ("min", "max") if p.norm == "min_max" else ("q01", "q99")
            consts.append((get(lo_k)[p.start:p.end], get(hi_k)[p.start:p.end]))
        elif p.norm in ("sincos", "none"):
            consts.append(None)
        else:
            raise ValueError(f"embodiment {spec.name}: unknown state normalisation {p.norm!r}")

    def fn(raw: jax.Array) -> jax.Array:
        raw = jnp.asarray(raw, jnp.float32)
        pieces = []
        for p, c in zip(spec.state, consts, strict=True):
            x = raw[..., p.start:p.end]
            if p.norm == "sincos":
                pieces += [jnp.sin(x), jnp.cos(x)]
            elif p.norm == "none":
                pieces.append(x)
            else:
                lo, hi = c
                ok = (hi - lo) > 1e-8
                pieces.append(jnp.where(ok, 2.0 * (x - lo) / np.where(ok, hi - lo, 1.0) - 1.0, 0.0))
        y = jnp.concatenate(pieces, axis=-1)
        return jnp.pad(y, [(0, 0)] * (y.ndim - 1) + [(0, spec.state_dim - y.shape[-1])])

    return fn


def action_affine(spec, stats: dict, action_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """(scale, offset) (action_dim,) with ``raw = normalised * scale + offset`` for ``spec``'s action parts
    (min_max / q01_q99 / none; the data pipeline's inverse, as one affine map so it runs on device).
    Dims past the spec's parts (padding) map to 0."""
    scale = np.zeros((action_dim,), np.float32)
    offset = np.zeros((action_dim,), np.float32)
    off = 0
    for p in spec.action:
        n = p.out_dim
        if p.norm == "none":
            scale[off:off + n] = 1.0
        elif p.norm in ("min_max", "q01_q99"):
            if p.key not in stats:
                raise KeyError(f"embodiment {spec.name}: the checkpoint's norm stats have no action key {p.key!r} "
                               f"(have {sorted(stats)})")
            s = stats[p.key]
            get = (lambda k, s=s: np.asarray(s[k] if isinstance(s, dict) else getattr(s, k), np.float64).reshape(-1))
            lo_k, hi_k = ("min", "max") if p.norm == "min_max" else ("q01", "q99")
            lo, hi = get(lo_k)[p.start:p.end], get(hi_k)[p.start:p.end]
            scale[off:off + n] = 0.5 * (hi - lo)
            offset[off:off + n] = lo + 0.5 * (hi - lo)
        else:
            raise ValueError(f"embodiment {spec.name}: action part {p.name or p.key!r} uses {p.norm!r}, which the "
                             "on-device de-normalisation does not support (only min_max, q01_q99, none)")
        off += n
    return scale, offset


def _embodiment_tables(cfg: Config, stats_by_emb: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per-slot (E, action_dim) de-normalisation tables for every embodiment the stats cover."""
    from wam_jax.data import transforms

    m = cfg.model.motion
    scale = np.ones((m.num_embodiments, m.action_dim), np.float32)
    offset = np.zeros((m.num_embodiments, m.action_dim), np.float32)
    for name, stats in stats_by_emb.items():
        spec = transforms.get_embodiment(name).with_normalization(cfg.data.normalization)
        if not 0 <= spec.slot < m.num_embodiments:
            raise ValueError(f"embodiment {name} has slot {spec.slot} outside model.motion.num_embodiments "
                             f"{m.num_embodiments}")
        scale[spec.slot], offset[spec.slot] = action_affine(spec, stats, m.action_dim)
    return scale, offset


def load_policy(checkpoint_dir: str, *, embodiment: str | None = None, max_batch: int = 8, seed: int = 0,
                warmup: bool = False, step: int | None = None, vae_conv_impl: str | None = None,
                motion_attention: str | None = None, host_transfer: str = DEFAULT_HOST_TRANSFER) -> Policy:
    """Restore a policy from a training checkpoint directory (params, config, norm stats, prompts).

    Args:
      checkpoint_dir: a directory written by the training loop (``wam_jax.train.checkpoint``: the stage's
        ``train.workdir``).
      embodiment: embodiment spec name to serve (default: the config's ``data.embodiment``).
      max_batch, seed: see :class:`Policy`.
      warmup: compile every device batch size now (servers do; tests need not).
      step: checkpoint step (default: the latest).
      vae_conv_impl, motion_attention: kernel choices, see :meth:`Policy.create` (default: "gemm" and
        "xla" on accelerators, the checkpoint config's on CPU).
      host_transfer: see :class:`Policy` (default "pinned_view": on an H100 0.28 ms per call less than
        "pinned_out", session 28, which was 0.46 ms less than "device", session 24).
    """
    from pathlib import Path

    from wam_jax.data import stats as stats_mod
    from wam_jax.data import transforms
    from wam_jax.train.checkpoint import load_for_inference

    if not Path(checkpoint_dir).is_dir():
        raise FileNotFoundError(f"checkpoint directory {checkpoint_dir} does not exist; pass the train.workdir "
                                "of a finished stage (python -m experiments.stage3 prints it)")
    cfg, params, extras = load_for_inference(checkpoint_dir, step=step)
    table = extras.get("prompt_table")
    if table is None:
        raise FileNotFoundError(f"{checkpoint_dir} has no prompt table (prompt_table.*); it was not written by "
                                "the training loop, or by an older version: re-save it with save_assets")
    name = embodiment or cfg.data.embodiment
    spec = transforms.get_embodiment(name).with_normalization(cfg.data.normalization)
    raw_stats = extras.get("norm_stats")
    if raw_stats is None:
        raise FileNotFoundError(f"{checkpoint_dir} has no norm_stats.json: a stage-1 (video-only) checkpoint "
                                "cannot act; pass a stage-2 or stage-3 checkpoint")
    # load_for_inference returns {embodiment: {column: KeyStats}}; raw JSON (with "format") is parsed here
    stats_by_emb = (stats_mod.stats_from_json(raw_stats, f"{checkpoint_dir}/norm_stats.json")
                    if "format" in raw_stats else raw_stats)
    if name not in stats_by_emb:
        raise KeyError(f"{checkpoint_dir}/norm_stats.json has no stats for embodiment {name!r} (has "
                       f"{sorted(stats_by_emb)}); pass embodiment= one of those")
    scale, offset = _embodiment_tables(cfg, stats_by_emb)
    stats = stats_by_emb[name]
    state_fn, raw_dim = None, None
    if len(spec.state_keys) == 1:
        raw_dim = spec.raw_state_dim
        state_fn = state_transform_host(spec, stats)
        state_fn_jax = state_transform_jax(spec, stats)
    else:
        state_fn_jax = None

    policy = Policy.create(
        cfg, params, table.prompts, np.asarray(table.table), action_scale=scale, action_offset=offset,
        embodiment_id=spec.slot, state_fn=state_fn, state_fn_jax=state_fn_jax, raw_state_dim=raw_dim,
        max_batch=max_batch, seed=seed, vae_conv_impl=vae_conv_impl, motion_attention=motion_attention,
        host_transfer=host_transfer, metadata={"checkpoint": str(Path(checkpoint_dir).absolute()), "step": extras.get("step"),
                  "embodiment": name, "raw_action_dim": spec.raw_action_dim},
    )
    if warmup:
        policy.warmup()
    return policy
