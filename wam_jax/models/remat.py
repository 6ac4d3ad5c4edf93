"""What a Video-DiT block keeps for its backward: the ``remat`` spec (``train.remat``).

A spec is a base, optionally followed by ``+EXTRA`` terms (extras need the "dots" base)::

    none              keep everything (no rematerialisation)
    full              keep only the block input; the backward recomputes the whole block
    dots              keep the matmul outputs; the fp32 norm / modulation / gate chain, RoPE, GELU
                      and the attention forward are recomputed
    dots+norms        + the three bf16 modulated-norm matmul inputs (3 x L x D per block): no norm
                      recompute. "dots_inputs" is the same spec under its older name.
    dots+attn         + the cuDNN attention forward's results (the two attention outputs, 2 x L x D
                      bf16, and their softmax statistics): the backward does not run the attention
                      forward again. With XLA attention (e.g. on a CPU) it keeps nothing more.
    dots+lnstats      + the three LayerNorms' mean and variance (fp32, 6 x L floats per block): the
                      backward's norm recompute becomes elementwise (no mean / variance reductions),
                      so it can fuse into the gradient reductions that consume it
    dots+attn+lnstats and any other combination of the extras

Every spec gives the same numbers; only memory and recompute differ.
"""

from __future__ import annotations

import jax

REMAT_BASES = ("none", "full", "dots")
REMAT_EXTRAS = ("norms", "attn", "lnstats")
REMAT_ALIASES = {"dots_inputs": "dots+norms"}
# the specs worth listing in help texts and errors (any "dots+..." combination is valid)
REMAT_POLICIES = ("none", "full", "dots", "dots_inputs", "dots+norms", "dots+attn", "dots+lnstats",
                  "dots+attn+lnstats")
MATMUL_INPUT = "video_block_matmul_input"  # checkpoint_name of the modulated norms ("norms")
LN_STATS = "video_block_ln_stats"  # checkpoint_name of the LayerNorm mean and variance ("lnstats")
# jax's cuDNN attention forward primitives ("dot_product_attention_fwd" and its "_wrapper"); the test
# suite checks that jax still names them so
CUDNN_ATTENTION_FWD = "dot_product_attention_fwd"
_NAMED_EXTRAS = {"norms": MATMUL_INPUT, "lnstats": LN_STATS}


def parse_remat(spec: str) -> tuple[str, frozenset[str]]:
    """"dots+attn" -> ("dots", {"attn"}); raises ValueError naming the spec and the grammar."""
    spec = REMAT_ALIASES.get(spec, spec)
    base, *extras = str(spec).split("+")
    bad = [e for e in extras if e not in REMAT_EXTRAS]
    if base not in REMAT_BASES or bad or len(set(extras)) != len(extras) or (extras and base != "dots"):
        raise ValueError(
            f"remat {spec!r}: must be one of {REMAT_BASES}, or 'dots' followed by '+EXTRA' terms from "
            f"{REMAT_EXTRAS} (each at most once), e.g. 'dots+attn'; 'dots_inputs' = 'dots+norms'")
    return base, frozenset(extras)


def block_policy(spec: str):
    """The ``jax.checkpoint`` policy of ``spec``, or None for "none" (no remat at all)."""
    base, extras = parse_remat(spec)
    if base == "none":
        return None
    if base == "full":
        return jax.checkpoint_policies.nothing_saveable
    if not extras:
        return jax.checkpoint_policies.dots_with_no_batch_dims_saveable
    names = tuple(_NAMED_EXTRAS[e] for e in sorted(extras) if e in _NAMED_EXTRAS)
    named = jax.checkpoint_policies.save_only_these_names(*names) if names else None
    keep_attention = "attn" in extras

    def policy(prim, *avals, **params) -> bool:
        # jax traces the cuDNN attention's custom-VJP forward inside the checkpoint, so the policy sees
        # that primitive, and keeping its results replaces the recompute
        return (jax.checkpoint_policies.dots_with_no_batch_dims_saveable(prim, *avals, **params)
                or (keep_attention and prim.name.startswith(CUDNN_ATTENTION_FWD))
                or (named is not None and named(prim, *avals, **params)))

    return policy
