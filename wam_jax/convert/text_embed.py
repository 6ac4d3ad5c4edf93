"""Cosmos-Predict2.5 prompt embeddings through a ``transformers`` text tower (offline; needs torch).

As Cosmos does (and diffusers' ``Cosmos2_5_PredictBasePipeline._get_prompt_embeds``): the prompt is
wrapped in a chat template with the system text below, tokenised and padded/truncated to ``max_tokens``
(512); the LLM runs with ``output_hidden_states=True``; every layer output except the embedding output
(``hidden_states[1:]``, the last is after the final norm) is normalised per token,
``(h - mean) / (std + 1e-8)`` (torch's unbiased std over features), and all are concatenated on the
feature axis: 28 layers x 3584 = 100352 per token for Cosmos-Reason1-7B (Qwen2.5-VL-7B).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from wam_jax.models.text import CACHE_FORMAT, read_prompt_cache

SYSTEM_PROMPT = "You are a helpful assistant who will provide prompts to an image generator."


def chat_token_ids(tokenizer: Any, prompt: str, max_tokens: int) -> list[int]:
    conversation = [
        {"role": "system", "content": [{"type": "text", "text": SYSTEM_PROMPT}]},
        {"role": "user", "content": [{"type": "text", "text": prompt}]},
    ]
    ids = tokenizer.apply_chat_template(conversation, tokenize=True, add_generation_prompt=False,
                                        add_vision_id=False, max_length=max_tokens, truncation=True,
                                        padding="max_length")
    if not isinstance(ids, list) and "input_ids" in ids:
        ids = ids["input_ids"]
    return list(ids)


def cosmos_prompt_embeddings(prompts: Sequence[str], model: Any, tokenizer: Any, max_tokens: int = 512,
                             device: str = "cpu") -> np.ndarray:
    """(P, max_tokens, num_layers * hidden) float32 embeddings, one prompt at a time."""
    import torch

    out = []
    for prompt in prompts:
        ids = torch.tensor([chat_token_ids(tokenizer, prompt, max_tokens)], dtype=torch.long, device=device)
        with torch.no_grad():
            hs = model(ids, output_hidden_states=True).hidden_states
        layers = []
        for h in hs[1:]:
            h = h.float()
            layers.append((h - h.mean(dim=-1, keepdim=True)) / (h.std(dim=-1, keepdim=True) + 1e-8))
        out.append(torch.cat(layers, dim=-1)[0].cpu().numpy())
    return np.stack(out)


def write_prompt_cache(path: str | Path, prompts: Sequence[str], embeddings: np.ndarray, dtype: str = "bfloat16"
                       ) -> tuple[str, ...]:
    """Write (or extend) the safetensors prompt cache; existing prompts are kept, new ones appended
    (a prompt already cached is replaced). Returns all prompts in the file, in index order."""
    import torch
    from safetensors.torch import save_file

    path = Path(path)
    if len(prompts) != len(embeddings):
        raise ValueError(f"{len(prompts)} prompts but {len(embeddings)} embeddings")
    tdtype = {"bfloat16": torch.bfloat16, "float32": torch.float32}[dtype]
    merged: dict[str, Any] = {}
    if path.exists():
        old_prompts, old = read_prompt_cache(path)
        for p in old_prompts:
            merged[p] = torch.from_numpy(np.asarray(old[p], np.float32)).to(tdtype)
    shapes = {tuple(v.shape) for v in merged.values()} | {tuple(e.shape) for e in embeddings}
    if len(shapes) > 1:
        raise ValueError(f"{path}: embeddings of different shapes {sorted(shapes)} cannot share one cache")
    for p, e in zip(prompts, embeddings, strict=True):
        merged[p] = torch.from_numpy(np.asarray(e, np.float32)).to(tdtype)
    order = tuple(merged)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file({f"emb_{i}": merged[p].contiguous() for i, p in enumerate(order)}, str(path),
              metadata={"format": CACHE_FORMAT, "prompts": json.dumps(list(order))})
    return order


def load_text_tower(model_dir: str | Path, dtype: str = "bfloat16", device: str = "cpu"):
    """(model, tokenizer) from a LOCAL directory (no hub access): Qwen2.5-VL (Cosmos-Reason1) when the
    config says so, any causal LM otherwise."""
    import torch
    import transformers

    model_dir = Path(model_dir)
    if not (model_dir / "config.json").exists():
        raise FileNotFoundError(f"{model_dir} is not a local transformers model directory (no config.json); "
                                "download Cosmos-Reason1-7B there first")
    tdtype = {"bfloat16": torch.bfloat16, "float32": torch.float32}[dtype]
    cfg = json.loads((model_dir / "config.json").read_text())
    archs = cfg.get("architectures") or []
    cls = (transformers.Qwen2_5_VLForConditionalGeneration if any("Qwen2_5_VL" in a for a in archs)
           else transformers.AutoModelForCausalLM)
    model = cls.from_pretrained(str(model_dir), dtype=tdtype, local_files_only=True).to(device).eval()
    tok = transformers.AutoTokenizer.from_pretrained(str(model_dir), local_files_only=True)
    return model, tok
