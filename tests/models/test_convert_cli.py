"""`python -m wam_jax.convert`: diffusers-layout safetensors DiT + official-layout .pt VAE (tiny preset
shapes) -> orbax checkpoint -> load_converted gives exactly the converter's params; bad files fail loudly."""

from __future__ import annotations

import jax
import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")

from wam_jax.configs import get_config  # noqa: E402
from wam_jax.convert import ConversionError, convert_dit, convert_vae, diffusers_to_official_vae  # noqa: E402
from wam_jax.convert.__main__ import main  # noqa: E402
from wam_jax.convert.checkpoint_io import load_converted  # noqa: E402


def _tiny_torch_models():
    from diffusers import AutoencoderKLWan, CosmosTransformer3DModel

    v = get_config("tiny").model.video
    a = get_config("tiny").model.vae
    torch.manual_seed(0)
    dit = CosmosTransformer3DModel(
        in_channels=17, out_channels=16, num_attention_heads=v.num_heads,
        attention_head_dim=v.model_channels // v.num_heads, num_layers=v.num_blocks, mlp_ratio=v.mlp_ratio,
        text_embed_dim=v.crossattn_dim, adaln_lora_dim=v.adaln_lora_dim, max_size=(16, 64, 64),
        rope_scale=(1.0, 3.0, 3.0), extra_pos_embed_type=None, use_crossattn_projection=True,
        crossattn_proj_in_channels=v.text_embed_dim, encoder_hidden_states_channels=v.crossattn_dim)
    vae = AutoencoderKLWan(base_dim=a.base_dim, z_dim=a.z_dim, dim_mult=list(a.dim_mult),
                           num_res_blocks=a.num_res_blocks, temperal_downsample=list(a.temporal_downsample))
    return dit, vae


def test_cli_writes_orbax_checkpoint(tmp_path):
    from safetensors.torch import save_file

    dit, vae = _tiny_torch_models()
    cfg = get_config("tiny").model
    dit_sd = {k: v.contiguous() for k, v in dit.state_dict().items()}
    save_file(dit_sd, str(tmp_path / "dit.safetensors"))
    off_vae = diffusers_to_official_vae(vae.state_dict(), cfg.vae)
    torch.save(off_vae, str(tmp_path / "Wan2.1_VAE.pth"))
    out = tmp_path / "converted"
    assert main(["--config", "tiny", "--dit", str(tmp_path / "dit.safetensors"),
                 "--vae", str(tmp_path / "Wan2.1_VAE.pth"), "--out", str(out)]) == 0
    loaded = load_converted(out)
    assert set(loaded) == {"video", "vae"}
    want_v = convert_dit(dit.state_dict(), cfg.video)
    want_a = convert_vae(vae.state_dict(), cfg.vae)
    for got, want in ((loaded["video"], want_v), (loaded["vae"], want_a)):
        gl, wl = jax.tree_util.tree_leaves_with_path(got), jax.tree_util.tree_leaves_with_path(want)
        assert [p for p, _ in gl] == [p for p, _ in wl]
        for (_, g), (_, w) in zip(gl, wl, strict=True):
            np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    with pytest.raises(FileExistsError):
        main(["--config", "tiny", "--dit", str(tmp_path / "dit.safetensors"), "--out", str(out)])


def test_cli_rejects_wrong_file(tmp_path):
    dit, vae = _tiny_torch_models()
    torch.save(vae.state_dict(), str(tmp_path / "vae.pt"))
    with pytest.raises(ConversionError, match="cannot tell the DiT checkpoint layout"):
        main(["--config", "tiny", "--dit", str(tmp_path / "vae.pt"), "--out", str(tmp_path / "o")])
    sd = dict(dit.state_dict())
    sd.pop("proj_out.weight")
    torch.save(sd, str(tmp_path / "dit.pt"))
    with pytest.raises(ConversionError, match="proj_out.weight"):
        main(["--config", "tiny", "--dit", str(tmp_path / "dit.pt"), "--out", str(tmp_path / "o2")])
    with pytest.raises(FileNotFoundError):
        main(["--config", "tiny", "--vae", str(tmp_path / "nope.pth"), "--out", str(tmp_path / "o3")])
