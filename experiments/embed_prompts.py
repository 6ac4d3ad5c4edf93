"""Embed prompts with the Cosmos text tower and write/extend the safetensors prompt cache.

  python -m experiments.embed_prompts --model /path/to/Cosmos-Reason1-7B --out runs/prompts.safetensors \
      --prompt "pick up the bottle" --prompt "kick the ball"
  python -m experiments.embed_prompts --model ... --out ... --dataset-root data/default/stage3

Then train with ``--model.text.kind cosmos_cache --model.text.cache-path runs/prompts.safetensors``.
"""

from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="local transformers directory of the text tower")
    ap.add_argument("--out", required=True, help="safetensors cache to create or extend")
    ap.add_argument("--prompt", action="append", default=[], help="a prompt (repeatable)")
    ap.add_argument("--prompts-file", default="", help="text file, one prompt per line")
    ap.add_argument("--dataset-root", action="append", default=[], help="LeRobot dataset root(s): embed its tasks")
    ap.add_argument("--max-tokens", type=int, default=512)
    ap.add_argument("--dtype", default="bfloat16", choices=["bfloat16", "float32"])
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args(argv)

    from wam_jax.convert.text_embed import cosmos_prompt_embeddings, load_text_tower, write_prompt_cache

    prompts = list(args.prompt)
    if args.prompts_file:
        with open(args.prompts_file) as f:
            prompts += [line.strip() for line in f if line.strip()]
    if args.dataset_root:
        from wam_jax.data.loader import collect_prompts

        prompts += list(collect_prompts(args.dataset_root))
    prompts = list(dict.fromkeys(prompts))
    if not prompts:
        ap.error("no prompts given (use --prompt, --prompts-file or --dataset-root)")
    model, tok = load_text_tower(args.model, args.dtype, args.device)
    emb = cosmos_prompt_embeddings(prompts, model, tok, args.max_tokens, args.device)
    order = write_prompt_cache(args.out, prompts, emb, args.dtype)
    print(f"embedded {len(prompts)} prompt(s) -> {args.out} ({len(order)} cached, rows {emb.shape[1:]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
