"""Import Wan2.1 VAE weights into :class:`wam_jax.models.vae.WanVAE` params.

Layouts:
* ``diffusers``: ``AutoencoderKLWan`` (``encoder.down_blocks.{k}``, ``encoder.mid_block.*``,
  ``decoder.up_blocks.{i}.resnets.{j}`` / ``.upsamplers.0``, ``quant_conv``, ``post_quant_conv``).
* ``official``: ``Wan2.1_VAE.pth`` / Cosmos ``tokenizer.pth`` (``encoder.downsamples.{k}``,
  ``encoder.middle.{0,1,2}``, ``encoder.head.{0,2}``, ``decoder.upsamples.{k}``, ``conv1``, ``conv2``;
  residual blocks as ``residual.{0,2,3,6}`` + ``shortcut``); 194 tensors for the released VAE.

Conv kernels are reordered OIDHW -> DHWIO (per-frame 2D convs OIHW -> 1HWIO), the attention block's 1x1
convs become Dense kernels and every ``gamma`` (C, 1, 1[, 1]) becomes (C,).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from wam_jax.configs import VAEConfig
from wam_jax.convert.common import (
    ConversionError,
    Spec,
    convert_state_dict,
    flatten_tree,
    t_conv1x1_as_dense,
    t_conv2d_as_3d,
    t_conv3d,
    t_vector,
)

LAYOUTS = ("diffusers", "official")

# sub-module names inside a residual block: ours -> (diffusers, official)
_RB = {"norm1": ("norm1", "residual.0"), "conv1": ("conv1", "residual.2"), "norm2": ("norm2", "residual.3"),
       "conv2": ("conv2", "residual.6"), "shortcut": ("conv_shortcut", "shortcut")}


def vae_param_shapes(cfg: VAEConfig) -> dict[tuple[str, ...], tuple[int, ...]]:
    """Flat {path: shape} of the WanVAE params (abstract)."""
    from wam_jax.models.vae import WanVAE

    s = 2 ** (len(cfg.dim_mult) - 1)
    shapes = jax.eval_shape(lambda: WanVAE(cfg).init(jax.random.PRNGKey(0), jnp.zeros((1, 1, s, s, 3)),
                                                     method=WanVAE.init_all))
    return {k: tuple(v.shape) for k, v in flatten_tree(nn.unbox(shapes)["params"]).items()}


def _decoder_index(cfg: VAEConfig) -> dict[int, tuple[str, str]]:
    """Our flat decoder index k -> (diffusers prefix, official prefix)."""
    out, k = {}, 0
    n = len(cfg.dim_mult)
    for i in range(n):
        for j in range(cfg.num_res_blocks + 1):
            out[k] = (f"decoder.up_blocks.{i}.resnets.{j}", f"decoder.upsamples.{k}")
            k += 1
        if i != n - 1:
            out[k] = (f"decoder.up_blocks.{i}.upsamplers.0", f"decoder.upsamples.{k}")
            k += 1
    return out


def _module_prefix(path: tuple[str, ...], cfg: VAEConfig, li: int) -> tuple[str, tuple[str, ...]]:
    """(torch prefix, remaining path inside the module) for one of our leaf paths."""
    top = path[0]
    if top in ("quant_conv", "post_quant_conv"):
        return (top, ("conv1", "conv2")[top == "post_quant_conv"])[li], path[1:]
    name, rest = path[1], path[2:]
    if name == "conv_in":
        return f"{top}.{('conv_in', 'conv1')[li]}", rest
    if name == "norm_out":
        return f"{top}.{('norm_out', 'head.0')[li]}", rest
    if name == "conv_out":
        return f"{top}.{('conv_out', 'head.2')[li]}", rest
    mids = {"mid_res_0": ("mid_block.resnets.0", "middle.0"), "mid_attn": ("mid_block.attentions.0", "middle.1"),
            "mid_res_1": ("mid_block.resnets.1", "middle.2")}
    if name in mids:
        return f"{top}.{mids[name][li]}", rest
    if name.startswith("down_"):
        k = int(name[5:])
        return f"encoder.{('down_blocks', 'downsamples')[li]}.{k}", rest
    if name.startswith("up_"):
        return _decoder_index(cfg)[int(name[3:])][li], rest
    raise ConversionError(f"no torch name for VAE param {'/'.join(path)}")


def vae_specs(cfg: VAEConfig, layout: str) -> list[Spec]:
    if layout not in LAYOUTS:
        raise ValueError(f"unknown VAE checkpoint layout {layout!r}; choose one of {LAYOUTS}")
    li = LAYOUTS.index(layout)
    specs = []
    for path, shape in vae_param_shapes(cfg).items():
        prefix, rest = _module_prefix(path, cfg, li)
        leaf = rest[-1]
        inner = rest[:-1]
        if len(inner) == 1 and inner[0] in _RB:  # residual block sub-module
            sub = _RB[inner[0]][li]
        elif len(inner) == 1 and inner[0] == "conv":  # resample spatial conv
            sub = "resample.1"
        elif len(inner) == 1:  # time_conv, norm, to_qkv, proj
            sub = inner[0]
        else:
            sub = ""
        base = f"{prefix}.{sub}" if sub else prefix
        if leaf == "gamma":
            specs.append(Spec(path, (f"{base}.gamma",), t_vector))
        elif leaf == "bias":
            specs.append(Spec(path, (f"{base}.bias",), t_vector))
        elif leaf == "kernel" and len(shape) == 2:
            specs.append(Spec(path, (f"{base}.weight",), t_conv1x1_as_dense))
        elif leaf == "kernel" and shape[0] == 1 and sub == "resample.1":
            specs.append(Spec(path, (f"{base}.weight",), t_conv2d_as_3d))
        elif leaf == "kernel":
            specs.append(Spec(path, (f"{base}.weight",), t_conv3d))
        else:
            raise ConversionError(f"no torch name for VAE param {'/'.join(path)}")
    return specs


def detect_vae_layout(state_dict: Mapping[str, Any]) -> str:
    keys = list(state_dict)
    if any(k.startswith("encoder.down_blocks.") for k in keys):
        return "diffusers"
    if any(k.startswith("encoder.downsamples.") for k in keys):
        return "official"
    raise ConversionError("cannot tell the VAE checkpoint layout: no 'encoder.down_blocks.*' (diffusers) or "
                          "'encoder.downsamples.*' (official Wan2.1) keys; pass layout= explicitly")


def convert_vae(state_dict: Mapping[str, Any], cfg: VAEConfig, layout: str = "auto") -> dict:
    """torch state dict -> ``{"params": ...}`` for WanVAE(cfg). Strict."""
    if layout == "auto":
        layout = detect_vae_layout(state_dict)
    params = convert_state_dict(state_dict, vae_specs(cfg, layout), vae_param_shapes(cfg),
                                what=f"Wan2.1 VAE ({layout} layout)")
    return {"params": params}


def diffusers_to_official_vae(state_dict: Mapping[str, Any], cfg: VAEConfig) -> dict[str, Any]:
    """Rename a diffusers ``AutoencoderKLWan`` state dict to the official Wan2.1 names (same tensors)."""
    d = {k: s.keys[0] for k, s in ((s.path, s) for s in vae_specs(cfg, "diffusers"))}
    o = {s.path: s.keys[0] for s in vae_specs(cfg, "official")}
    ren = {d[p]: o[p] for p in d}
    missing = [k for k in state_dict if k not in ren]
    if missing:
        raise ConversionError(f"diffusers VAE keys with no official name: {missing}")
    return {ren[k]: v for k, v in state_dict.items()}
