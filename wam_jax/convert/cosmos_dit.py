"""Import Cosmos-Predict2.5 DiT weights into :class:`wam_jax.models.video_dit.VideoDiT` params.

Two layouts:
* ``diffusers``: ``CosmosTransformer3DModel`` (``patch_embed.*``, ``time_embed.*``, ``transformer_blocks.{i}.*``,
  ``norm_out.*``, ``proj_out.*``, ``crossattn_proj.*``).
* ``official``: the Cosmos-Predict2.5 ``.pt`` (``net.`` prefix; ``x_embedder.*``, ``t_embedder.1.*``,
  ``blocks.{i}.*``, ``final_layer.*``; 569 tensors for the 2B) whose buffers (``pos_embedder.*``,
  ``accum_*``, ``*._extra_state``) are ignored.

Both use the same patch-vector order (channel-major) and output order (channel-minor) as our module, so
every tensor is a plain transpose (Linear) or copy (norm weights, biases); per-block tensors are stacked
on the scan axis.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from wam_jax.configs import VideoDiTConfig
from wam_jax.convert.common import (
    ConversionError,
    Spec,
    convert_state_dict,
    flatten_tree,
    strip_prefix,
    t_linear,
    t_vector,
)

LAYOUTS = ("diffusers", "official")

OFFICIAL_IGNORE = (r"^pos_embedder\.", r"^accum_", r"\._extra_state$", r"^logvar\.")

# our path (under the top level)  ->  (diffusers key, official key, transform)
_TOP = {
    ("x_embedder", "kernel"): ("patch_embed.proj.weight", "x_embedder.proj.1.weight", t_linear),
    ("t_embedder", "linear_1", "kernel"): ("time_embed.t_embedder.linear_1.weight", "t_embedder.1.linear_1.weight",
                                           t_linear),
    ("t_embedder", "linear_2", "kernel"): ("time_embed.t_embedder.linear_2.weight", "t_embedder.1.linear_2.weight",
                                           t_linear),
    ("t_embedding_norm", "scale"): ("time_embed.norm.weight", "t_embedding_norm.weight", t_vector),
    ("crossattn_proj", "kernel"): ("crossattn_proj.0.weight", "crossattn_proj.0.weight", t_linear),
    ("crossattn_proj", "bias"): ("crossattn_proj.0.bias", "crossattn_proj.0.bias", t_vector),
    ("final_layer", "adaln_modulation", "linear_1", "kernel"): ("norm_out.linear_1.weight",
                                                                "final_layer.adaln_modulation.1.weight", t_linear),
    ("final_layer", "adaln_modulation", "linear_2", "kernel"): ("norm_out.linear_2.weight",
                                                                "final_layer.adaln_modulation.2.weight", t_linear),
    ("final_layer", "linear", "kernel"): ("proj_out.weight", "final_layer.linear.weight", t_linear),
}

# our path inside blocks/layers  ->  (diffusers suffix of transformer_blocks.{i}., official suffix of blocks.{i}.)
_BLOCK: dict[tuple[str, ...], tuple[str, str, Any]] = {}
for _ours, _diff in (("self_attn", "attn1"), ("cross_attn", "attn2")):
    for _p, _dp in (("q_proj", "to_q"), ("k_proj", "to_k"), ("v_proj", "to_v"), ("output_proj", "to_out.0")):
        _BLOCK[(_ours, _p, "kernel")] = (f"{_diff}.{_dp}.weight", f"{_ours}.{_p}.weight", t_linear)
    for _p, _dp in (("q_norm", "norm_q"), ("k_norm", "norm_k")):
        _BLOCK[(_ours, _p, "scale")] = (f"{_diff}.{_dp}.weight", f"{_ours}.{_p}.weight", t_vector)
_BLOCK[("mlp", "layer1", "kernel")] = ("ff.net.0.proj.weight", "mlp.layer1.weight", t_linear)
_BLOCK[("mlp", "layer2", "kernel")] = ("ff.net.2.weight", "mlp.layer2.weight", t_linear)
for _ours, _diff in (("self_attn", "norm1"), ("cross_attn", "norm2"), ("mlp", "norm3")):
    for _j in (1, 2):
        _BLOCK[(f"adaln_modulation_{_ours}", f"linear_{_j}", "kernel")] = (
            f"{_diff}.linear_{_j}.weight", f"adaln_modulation_{_ours}.{_j}.weight", t_linear)


def dit_param_shapes(cfg: VideoDiTConfig) -> dict[tuple[str, ...], tuple[int, ...]]:
    """Flat {path: shape} of the VideoDiT params for ``cfg`` (abstract; nothing is allocated)."""
    from wam_jax.models.video_dit import VideoDiT

    model = VideoDiT(cfg)
    p = cfg.patch_spatial
    text_dim = cfg.text_embed_dim if cfg.use_crossattn_projection else cfg.crossattn_dim
    shapes = jax.eval_shape(lambda: model.init(
        jax.random.PRNGKey(0), jnp.zeros((1, cfg.patch_temporal, p, p, cfg.latent_channels)),
        jnp.zeros((1, cfg.patch_temporal)), jnp.zeros((1, cfg.patch_temporal)), jnp.zeros((1, 1, text_dim))))
    flat = flatten_tree(nn.unbox(shapes)["params"])
    return {k: tuple(v.shape) for k, v in flat.items()}


def dit_specs(cfg: VideoDiTConfig, layout: str) -> list[Spec]:
    """One :class:`Spec` per VideoDiT leaf for the given torch layout."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown DiT checkpoint layout {layout!r}; choose one of {LAYOUTS}")
    li = LAYOUTS.index(layout)
    specs = []
    for path, entry in _TOP.items():
        if path[0] == "crossattn_proj" and not cfg.use_crossattn_projection:
            continue
        specs.append(Spec(path, (entry[li],), entry[2]))
    blk = "transformer_blocks" if layout == "diffusers" else "blocks"
    for path, entry in _BLOCK.items():
        keys = tuple(f"{blk}.{i}.{entry[li]}" for i in range(cfg.num_blocks))
        specs.append(Spec(("blocks", "layers") + path, keys, entry[2], stacked=True))
    return specs


def detect_dit_layout(state_dict: Mapping[str, Any]) -> str:
    keys = list(state_dict)
    if any(k.startswith("transformer_blocks.") for k in keys):
        return "diffusers"
    if any(k.startswith(("net.blocks.", "blocks.")) for k in keys):
        return "official"
    raise ConversionError("cannot tell the DiT checkpoint layout: no 'transformer_blocks.*' (diffusers) or "
                          "'[net.]blocks.*' (official Cosmos) keys; pass layout= explicitly")


def convert_dit(state_dict: Mapping[str, Any], cfg: VideoDiTConfig, layout: str = "auto") -> dict:
    """torch state dict -> ``{"params": ...}`` for VideoDiT(cfg). Strict (see ``convert_state_dict``)."""
    if layout == "auto":
        layout = detect_dit_layout(state_dict)
    ignore: tuple[str, ...] = ()
    if layout == "official":
        state_dict = strip_prefix(state_dict, "net.")
        ignore = OFFICIAL_IGNORE
    params = convert_state_dict(state_dict, dit_specs(cfg, layout), dit_param_shapes(cfg),
                                what=f"Cosmos DiT ({layout} layout)", ignore=ignore)
    return {"params": params}


def diffusers_to_official_dit(state_dict: Mapping[str, Any], num_blocks: int) -> dict[str, Any]:
    """Rename a diffusers-layout DiT state dict to the official ``net.``-prefixed layout (same tensors)."""
    ren = {d: o for d, o, _ in _TOP.values()}
    for d, o, _ in _BLOCK.values():
        for i in range(num_blocks):
            ren[f"transformer_blocks.{i}.{d}"] = f"blocks.{i}.{o}"
    out = {}
    for k, v in state_dict.items():
        if k not in ren:
            raise ConversionError(f"diffusers DiT key {k!r} has no official name")
        out["net." + ren[k]] = v
    return out
