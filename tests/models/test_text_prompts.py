"""Prompt tables (builtin bytes / Cosmos embedding cache), TextEncoder, and the Cosmos prompt-embedding
path through transformers (tiny random Qwen2, no downloads) checked against diffusers' pipeline code."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_dtypes
import numpy as np
import pytest

from wam_jax.configs import TextConfig, get_config
from wam_jax.models.text import PromptTable, TextEncoder, build_prompt_table, byte_tokens
from wam_jax.nn.init import numpy_init

NTOK = 160  # > chat template + system text + prompt bytes, so prompts differ
PROMPTS = ["pick up the bottle", "kick the ball", "pick up the bottle", "walk to the red door"]


def test_builtin_table_index_and_roundtrip(tmp_path):
    cfg = get_config("tiny").model.text
    t = build_prompt_table(PROMPTS, cfg)
    assert t.kind == "builtin" and t.prompts == ("pick up the bottle", "kick the ball", "walk to the red door")
    assert t.table.shape == (3, cfg.max_tokens) and t.table.dtype == np.int32
    assert t.index("kick the ball") == 1
    np.testing.assert_array_equal(t.table[1][:4], np.frombuffer(b"kick", np.uint8) + 1)
    assert (t.table[1][len("kick the ball"):] == 0).all()
    with pytest.raises(KeyError, match="'open the fridge'"):
        t.index("open the fridge")
    t.save(tmp_path)
    t2 = PromptTable.load(tmp_path)
    assert t2.prompts == t.prompts and t2.kind == t.kind
    np.testing.assert_array_equal(t2.table, t.table)
    assert byte_tokens("héllo", 3).tolist() == [ord("h") + 1, 0xC3 + 1, 0xA9 + 1]


def test_text_encoder_builtin_and_identity():
    cfg = get_config("tiny").model.text
    table = build_prompt_table(PROMPTS, cfg)
    enc = TextEncoder(cfg, out_dim=24)
    rows = jnp.asarray(table.table)
    params = numpy_init(jax.eval_shape(lambda: enc.init(jax.random.PRNGKey(0), rows)))
    leaves = jax.tree_util.tree_leaves(params["params"], is_leaf=lambda x: isinstance(x, nn.Partitioned))
    assert all(isinstance(x, nn.Partitioned) for x in leaves)
    fwd = jax.jit(lambda p, r: enc.apply(p, r))
    out = fwd(nn.unbox(params), rows)
    assert out.shape == (3, cfg.max_tokens, 24)
    assert not np.allclose(np.asarray(out[0]), np.asarray(out[1]))
    # padding keys are masked: changing a padded-out tail token id does not change the real tokens' output
    n = len(table.prompts[1])
    tweaked = rows.at[1, n + 1:].set(0).at[1, n].set(0)
    out2 = fwd(nn.unbox(params), tweaked)
    np.testing.assert_allclose(np.asarray(out2[1, :n]), np.asarray(out[1, :n]), rtol=1e-5, atol=1e-6)
    ident = TextEncoder(TextConfig(kind="cosmos_cache", max_tokens=4), out_dim=6)
    x = jnp.ones((2, 4, 6), jnp.bfloat16)
    assert ident.apply({}, x) is x or np.array_equal(np.asarray(ident.apply({}, x)), np.asarray(x))
    with pytest.raises(ValueError, match="text_embed_dim"):
        ident.apply({}, jnp.ones((2, 4, 5)))


# ------------------------------------------------------------------ Cosmos text tower (tiny Qwen2)
torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

CHAT_TEMPLATE = (
    "{% for m in messages %}<|im_start|>{{ m['role'] }} "
    "{% if m['content'] is string %}{{ m['content'] }}{% else %}{% for c in m['content'] %}{{ c['text'] }}"
    "{% endfor %}{% endif %}<|im_end|> {% endfor %}"
)


def _tiny_tower():
    """Random 3-layer Qwen2 + a byte-level BPE tokenizer with no merges (one token per byte), built in
    memory; it survives save_pretrained / AutoTokenizer round trips unchanged."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers

    alphabet = sorted(pre_tokenizers.ByteLevel.alphabet())
    vocab = {ch: i for i, ch in enumerate(alphabet)}
    tk = Tokenizer(models.BPE(vocab=vocab, merges=[]))
    tk.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tk.decoder = decoders.ByteLevel()
    tok = transformers.PreTrainedTokenizerFast(tokenizer_object=tk)
    tok.add_special_tokens({"pad_token": "<|endoftext|>",
                            "additional_special_tokens": ["<|im_start|>", "<|im_end|>"]})
    tok.chat_template = CHAT_TEMPLATE
    torch.manual_seed(0)
    qcfg = transformers.Qwen2Config(vocab_size=len(tok), hidden_size=32, intermediate_size=64, num_hidden_layers=3,
                                    num_attention_heads=4, num_key_value_heads=2, max_position_embeddings=256,
                                    pad_token_id=tok.pad_token_id)
    model = transformers.Qwen2ForCausalLM(qcfg).eval()
    return model, tok


@pytest.fixture(scope="module")
def tower():
    return _tiny_tower()


def test_cosmos_embeddings_match_diffusers_pipeline(tower):
    from diffusers.pipelines.cosmos.pipeline_cosmos2_5_predict import Cosmos2_5_PredictBasePipeline

    from wam_jax.convert.text_embed import cosmos_prompt_embeddings

    model, tok = tower
    prompts = ["pick up the bottle", "kick the ball"]
    ours = cosmos_prompt_embeddings(prompts, model, tok, max_tokens=NTOK)
    assert ours.shape == (2, NTOK, 3 * 32)  # all 3 layer outputs x hidden 32
    fake = type("P", (), {})()
    fake.tokenizer, fake.text_encoder = tok, model
    with torch.no_grad():
        ref = Cosmos2_5_PredictBasePipeline._get_prompt_embeds(
            fake, prompts, max_sequence_length=NTOK, device=torch.device("cpu"), dtype=torch.float32).numpy()
    np.testing.assert_allclose(ours, ref, rtol=1e-5, atol=1e-5)
    # each layer slice is normalised per token (zero mean, unit unbiased std)
    sl = ours[0, :, 32:64]
    np.testing.assert_allclose(sl.mean(-1), 0.0, atol=1e-5)
    np.testing.assert_allclose(sl.std(-1, ddof=1), 1.0, atol=1e-4)


def test_cache_cli_and_table(tower, tmp_path):
    from experiments.embed_prompts import main

    model, tok = tower
    model_dir = tmp_path / "tower"
    model.save_pretrained(model_dir)
    tok.save_pretrained(model_dir)
    cache = tmp_path / "prompts.safetensors"
    common = ["--model", str(model_dir), "--out", str(cache), "--max-tokens", str(NTOK), "--dtype", "float32"]
    assert main(common + ["--prompt", "pick up the bottle", "--prompt", "kick the ball"]) == 0
    assert main(common + ["--prompt", "walk to the red door"]) == 0  # appends to the cache
    tcfg = TextConfig(kind="cosmos_cache", max_tokens=NTOK, cache_path=str(cache))
    table = build_prompt_table(PROMPTS, tcfg)
    assert table.kind == "cosmos_cache" and table.table.shape == (3, NTOK, 96)
    assert table.table.dtype == np.float32
    from wam_jax.convert.text_embed import cosmos_prompt_embeddings

    want = cosmos_prompt_embeddings(["walk to the red door"], model, tok, max_tokens=NTOK)[0]
    np.testing.assert_allclose(table.table[table.index("walk to the red door")], want, rtol=1e-5, atol=1e-5)
    with pytest.raises(KeyError) as e:
        build_prompt_table(["kick the ball", "open the fridge"], tcfg)
    assert "'open the fridge'" in str(e.value) and "experiments.embed_prompts" in str(e.value)
    with pytest.raises(KeyError, match="experiments.embed_prompts"):
        table.index("open the fridge")
    bf = PromptTable(table.prompts, "cosmos_cache", table.table.astype(ml_dtypes.bfloat16))
    bf.save(tmp_path / "tbl")
    t2 = PromptTable.load(tmp_path / "tbl")
    assert t2.table.dtype == ml_dtypes.bfloat16 and t2.prompts == table.prompts
    np.testing.assert_array_equal(t2.table.view(np.uint16), bf.table.view(np.uint16))
    enc = TextEncoder(tcfg, out_dim=96)
    rows = enc.apply({}, jnp.asarray(table.table[[0, 2]]))
    assert rows.shape == (2, NTOK, 96)
