"""Text conditioning: prompt tables and the text encoder module.

Prompts are referred to by integer ``prompt_id`` into a :class:`PromptTable`; the train step gathers
``table[prompt_id]`` on device and feeds the rows to :class:`TextEncoder`:

* ``builtin`` (tiny/small presets): rows are UTF-8 byte tokens (P, max_tokens) int32 (0 = padding,
  byte b -> b + 1); :class:`TextEncoder` is a small pre-LN transformer trained with the model.
* ``cosmos_cache`` (full size): rows are precomputed Cosmos-Reason1 embeddings (P, max_tokens, 100352)
  read from the safetensors cache written by ``python -m experiments.embed_prompts``;
  :class:`TextEncoder` is the identity (the DiT's ``crossattn_proj`` does the 100352 -> 1024 projection).

Cache file format (safetensors): one tensor ``emb_{i}`` (max_tokens, D) per prompt, metadata
``{"prompts": json list of the prompts in index order, "format": "wam_jax.prompt_cache.v1"}``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_dtypes
import numpy as np

from wam_jax.configs import TextConfig
from wam_jax.nn.attention import attention
from wam_jax.nn.axes import Dense, logical_param
from wam_jax.nn.norms import layer_norm

KINDS = ("builtin", "cosmos_cache")
BYTE_VOCAB = 257  # 0 = padding, 1..256 = bytes
CACHE_FORMAT = "wam_jax.prompt_cache.v1"
EMBED_COMMAND = "python -m experiments.embed_prompts --model <Cosmos-Reason1 dir> --out <cache.safetensors> --prompt ..."


@dataclasses.dataclass(frozen=True)
class PromptTable:
    """Prompts and their model-ready rows: ``table[i]`` belongs to ``prompts[i]``.

    kind ``builtin``: ``table`` (P, max_tokens) int32 byte tokens. kind ``cosmos_cache``: ``table``
    (P, max_tokens, text_embed_dim) bfloat16/float32 embeddings.
    """

    prompts: tuple[str, ...]
    kind: str
    table: np.ndarray

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"PromptTable kind must be one of {KINDS}, got {self.kind!r}")
        if len(set(self.prompts)) != len(self.prompts):
            raise ValueError("PromptTable prompts must be unique")
        if self.table.shape[0] != len(self.prompts):
            raise ValueError(f"PromptTable has {len(self.prompts)} prompts but {self.table.shape[0]} table rows")
        want = 2 if self.kind == "builtin" else 3
        if self.table.ndim != want:
            raise ValueError(f"PromptTable kind {self.kind!r} needs a {want}-D table, got shape {self.table.shape}")

    def __len__(self) -> int:
        return len(self.prompts)

    def index(self, prompt: str) -> int:
        """Row of ``prompt``; an unknown prompt raises naming it and the command that embeds it."""
        try:
            return self.prompts.index(prompt)
        except ValueError:
            hint = (f"; embed it with `{EMBED_COMMAND}` and rebuild the table" if self.kind == "cosmos_cache"
                    else "; rebuild the prompt table with this prompt included")
            raise KeyError(f"prompt {prompt!r} is not in the prompt table ({len(self)} prompts){hint}") from None

    def rows(self, prompt_ids: Any) -> np.ndarray:
        return self.table[np.asarray(prompt_ids)]

    # ------------------------------------------------------------------------------------- save/load
    def save(self, directory: str | Path) -> None:
        """Write ``prompt_table.json`` (prompts, kind, dtype, shape) and ``prompt_table.npy``."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        arr, dtype = self.table, str(self.table.dtype)
        if self.table.dtype == ml_dtypes.bfloat16:
            arr, dtype = self.table.view(np.uint16), "bfloat16"
        np.save(d / "prompt_table.npy", arr, allow_pickle=False)
        meta = {"kind": self.kind, "prompts": list(self.prompts), "dtype": dtype, "shape": list(self.table.shape)}
        (d / "prompt_table.json").write_text(json.dumps(meta, indent=2))

    @classmethod
    def load(cls, directory: str | Path) -> PromptTable:
        d = Path(directory)
        jpath, npath = d / "prompt_table.json", d / "prompt_table.npy"
        for p in (jpath, npath):
            if not p.exists():
                raise FileNotFoundError(f"prompt table file {p} is missing (written by PromptTable.save)")
        meta = json.loads(jpath.read_text())
        arr = np.load(npath, allow_pickle=False)
        if meta["dtype"] == "bfloat16":
            arr = arr.view(ml_dtypes.bfloat16)
        if list(arr.shape) != list(meta["shape"]):
            raise ValueError(f"{npath}: shape {arr.shape} does not match {jpath} shape {meta['shape']}")
        return cls(tuple(meta["prompts"]), meta["kind"], arr)


# ----------------------------------------------------------------------------------------- building
def byte_tokens(prompt: str, max_tokens: int) -> np.ndarray:
    """UTF-8 bytes + 1, truncated / zero-padded to ``max_tokens`` (int32)."""
    ids = np.frombuffer(prompt.encode("utf-8"), np.uint8).astype(np.int32)[:max_tokens] + 1
    out = np.zeros(max_tokens, np.int32)
    out[: len(ids)] = ids
    return out


def _unique(prompts: Iterable[str]) -> tuple[str, ...]:
    seen: dict[str, None] = {}
    for p in prompts:
        if not isinstance(p, str):
            raise TypeError(f"prompts must be strings, got {type(p).__name__}: {p!r}")
        seen.setdefault(p, None)
    return tuple(seen)


def read_prompt_cache(path: str | Path) -> tuple[tuple[str, ...], dict[str, np.ndarray]]:
    """(prompts in file order, {prompt: (N, D) array}) from a cache written by embed_prompts."""
    from safetensors import safe_open

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"prompt embedding cache {path} does not exist; create it with `{EMBED_COMMAND}`")
    with safe_open(str(path), framework="flax") as f:
        meta = f.metadata() or {}
        if meta.get("format") != CACHE_FORMAT or "prompts" not in meta:
            raise ValueError(f"{path} is not a wam_jax prompt cache (metadata format {meta.get('format')!r}); "
                             f"create it with `{EMBED_COMMAND}`")
        prompts = tuple(json.loads(meta["prompts"]))
        embs = {p: np.asarray(f.get_tensor(f"emb_{i}")) for i, p in enumerate(prompts)}
    return prompts, embs


def build_prompt_table(prompts: Sequence[str], text_cfg: TextConfig, cache_path: str | Path | None = None
                       ) -> PromptTable:
    """Table for the unique ``prompts`` (order kept). cosmos_cache reads ``cache_path`` (default
    ``text_cfg.cache_path``); prompts missing from the cache raise one error listing all of them."""
    uniq = _unique(prompts)
    if not uniq:
        raise ValueError("build_prompt_table needs at least one prompt")
    if text_cfg.kind == "builtin":
        table = np.stack([byte_tokens(p, text_cfg.max_tokens) for p in uniq])
        return PromptTable(uniq, "builtin", table)
    if text_cfg.kind != "cosmos_cache":
        raise ValueError(f"TextConfig.kind must be one of {KINDS}, got {text_cfg.kind!r}")
    path = cache_path or text_cfg.cache_path
    if not path:
        raise ValueError(f"TextConfig.kind='cosmos_cache' needs model.text.cache_path (a safetensors file from "
                         f"`{EMBED_COMMAND}`)")
    _, embs = read_prompt_cache(path)
    missing = [p for p in uniq if p not in embs]
    if missing:
        listed = "\n".join(f"  {p!r}" for p in missing)
        raise KeyError(f"{len(missing)} prompt(s) have no cached embedding in {path}:\n{listed}\n"
                       f"embed them with `{EMBED_COMMAND}` (one --prompt per prompt; the cache is appended)")
    rows = [embs[p] for p in uniq]
    bad = [(p, r.shape) for p, r in zip(uniq, rows, strict=True) if r.ndim != 2 or r.shape[0] != text_cfg.max_tokens]
    if bad:
        raise ValueError(f"{path}: embeddings must be (max_tokens={text_cfg.max_tokens}, D); got {bad[:3]}")
    return PromptTable(uniq, "cosmos_cache", np.stack(rows))


# ------------------------------------------------------------------------------------------- module
class _TextBlock(nn.Module):
    heads: int
    dtype: Any

    @nn.compact
    def __call__(self, x, key_mask):
        b, n, d = x.shape
        hd = d // self.heads
        h = layer_norm(x, 1e-6).astype(self.dtype)
        qkv = Dense(3 * d, axes=("embed", "heads"), use_bias=True, dtype=self.dtype, name="qkv")(h)
        q, k, v = (a.reshape(b, n, self.heads, hd) for a in jnp.split(qkv, 3, axis=-1))
        o = jax.nn.dot_product_attention(q, k, v, mask=key_mask[:, None, None, :]) if key_mask is not None \
            else attention(q, k, v)
        x = x + Dense(d, axes=("heads", "embed"), use_bias=True, dtype=self.dtype, name="out")(o.reshape(b, n, d))
        h = layer_norm(x, 1e-6).astype(self.dtype)
        h = nn.gelu(Dense(4 * d, axes=("embed", "mlp"), use_bias=True, dtype=self.dtype, name="fc1")(h),
                    approximate=False)
        return x + Dense(d, axes=("mlp", "embed"), use_bias=True, dtype=self.dtype, name="fc2")(h)


class TextEncoder(nn.Module):
    """``__call__(table_rows)`` -> (B, N, out_dim).

    builtin: byte tokens (B, N) int32 -> embed + learned positions -> ``builtin_layers`` pre-LN blocks
    (padding keys masked) -> LN -> Linear(out_dim). cosmos_cache: rows (B, N, out_dim) pass through.
    """

    cfg: TextConfig
    out_dim: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, table_rows: jax.Array) -> jax.Array:
        cfg = self.cfg
        if cfg.kind == "cosmos_cache":
            if table_rows.ndim != 3 or table_rows.shape[-1] != self.out_dim:
                raise ValueError(f"TextEncoder(cosmos_cache) expects embeddings (B, N, {self.out_dim}), got "
                                 f"{table_rows.shape}; was the cache built for this model's text_embed_dim?")
            return table_rows
        if cfg.kind != "builtin":
            raise ValueError(f"TextConfig.kind must be one of {KINDS}, got {cfg.kind!r}")
        if table_rows.ndim != 2 or not jnp.issubdtype(table_rows.dtype, jnp.integer):
            raise ValueError(f"TextEncoder(builtin) expects int token rows (B, N), got {table_rows.shape} "
                             f"{table_rows.dtype}")
        n, w = table_rows.shape[1], cfg.builtin_width
        if n > cfg.max_tokens:
            raise ValueError(f"TextEncoder got {n} tokens > TextConfig.max_tokens={cfg.max_tokens}")
        emb = logical_param(self, "embedding", nn.initializers.normal(0.02), (BYTE_VOCAB, w), ("vocab", "embed"))
        pos = logical_param(self, "position", nn.initializers.normal(0.02), (cfg.max_tokens, w), (None, "embed"))
        x = jnp.take(emb, table_rows, axis=0) + pos[:n]
        key_mask = table_rows > 0
        # a prompt with no tokens at all would mask every key: let it attend to position 0 instead
        key_mask = key_mask.at[:, 0].set(True)
        for i in range(cfg.builtin_layers):
            x = _TextBlock(cfg.builtin_heads, self.dtype, name=f"block_{i}")(x, key_mask)
        x = layer_norm(x, 1e-6)
        return Dense(self.out_dim, axes=("embed", None), use_bias=True, dtype=self.dtype, name="proj")(x).astype(
            jnp.float32)
