"""Write / read converted weights: ``<out>/video`` and ``<out>/vae`` orbax checkpoints holding
``{"params": ...}`` for VideoDiT and WanVAE, plus ``<out>/converted.json`` (the config and sources).

``load_converted(dir)`` returns ``{"video": {"params": ...}, "vae": {"params": ...}}`` (whichever exist):
the same top-level names as ``MotionWAM``'s params tree, so a stage-1 init can graft them in.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wam_jax import configs
from wam_jax.convert.common import unflatten_tree


def save_converted(out_dir: str | Path, cfg: configs.Config, parts: dict[str, Any], sources: dict[str, Any]) -> Path:
    import orbax.checkpoint as ocp

    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    for name, params in parts.items():
        if name not in ("video", "vae"):
            raise ValueError(f"converted part must be 'video' or 'vae', got {name!r}")
        target = out / name
        if target.exists():
            raise FileExistsError(f"{target} already exists; choose a new --out directory")
        tree = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float32), params)
        ckptr = ocp.StandardCheckpointer()
        ckptr.save(target, tree)
        ckptr.wait_until_finished()
    meta = {"config": configs.to_dict(cfg), "parts": sorted(parts), "sources": sources,
            "format": "wam_jax.converted.v1"}
    (out / "converted.json").write_text(json.dumps(meta, indent=2))
    return out


def load_converted(directory: str | Path) -> dict[str, Any]:
    """{"video": {"params": ...}, "vae": {"params": ...}} from a ``python -m wam_jax.convert`` output."""
    import orbax.checkpoint as ocp

    from wam_jax.convert.cosmos_dit import dit_param_shapes
    from wam_jax.convert.wan_vae import vae_param_shapes

    d = Path(directory).resolve()
    meta_path = d / "converted.json"
    if not meta_path.exists():
        raise FileNotFoundError(f"{meta_path} missing: {d} is not an output of `python -m wam_jax.convert`")
    meta = json.loads(meta_path.read_text())
    cfg = configs.from_dict(configs.Config, meta["config"])
    out = {}
    for name in meta["parts"]:
        shapes = dit_param_shapes(cfg.model.video) if name == "video" else vae_param_shapes(cfg.model.vae)
        target = {"params": unflatten_tree({k: jax.ShapeDtypeStruct(s, jnp.float32) for k, s in shapes.items()})}
        out[name] = ocp.StandardCheckpointer().restore(d / name, target)
    return out
