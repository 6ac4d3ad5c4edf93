"""PyTorch -> Flax importers for the Cosmos-Predict2.5 DiT and the Wan2.1 VAE (``python -m wam_jax.convert``)."""

from wam_jax.convert.common import ConversionError, load_state_dict
from wam_jax.convert.cosmos_dit import convert_dit, diffusers_to_official_dit, dit_param_shapes
from wam_jax.convert.wan_vae import convert_vae, diffusers_to_official_vae, vae_param_shapes

__all__ = [
    "ConversionError", "convert_dit", "convert_vae", "diffusers_to_official_dit", "diffusers_to_official_vae",
    "dit_param_shapes", "load_state_dict", "vae_param_shapes",
]
