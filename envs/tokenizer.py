"""Our motion tokenizer: an FSQ autoencoder with SONIC's token shape (2 tokens x 32 dims, 32 levels k/16).

    encode: window (WINDOW=5, 35) -> normalise -> MLP -> bound -> FSQ round -> token (64,) on the grid
    decode: token (64,) -> MLP -> window (5, 35) (root velocity, height, orientation, 29 joints)

The FSQ bound maps the encoder output z to (-16, 15) via 15.5 * tanh(z) - 0.5 and rounds with
``wam_jax.motion_tokens.quantize`` (straight-through gradient in training), so every token is exactly
on SONIC's grid {-1, -15/16, ..., 15/16}. Params are a flat dict of float32 arrays saved as ``.npz``
(``envs/assets/motion_tokenizer.npz``, committed) together with the feature mean/std.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs.tokenizer_motions import FRAME_DIM, WINDOW
from wam_jax import motion_tokens

TOKEN_DIM = motion_tokens.TOKEN_VALUES  # 64
IN_DIM = WINDOW * FRAME_DIM
DEFAULT_WEIGHTS = Path(__file__).parent / "assets" / "motion_tokenizer.npz"
HIDDEN = (384, 384)


def init_params(rng, hidden=HIDDEN) -> dict:
    dims_e = (IN_DIM,) + tuple(hidden) + (TOKEN_DIM,)
    dims_d = (TOKEN_DIM,) + tuple(hidden) + (IN_DIM,)
    p = {}
    keys = jax.random.split(rng, len(dims_e) + len(dims_d))
    k = 0
    for prefix, dims in (("enc", dims_e), ("dec", dims_d)):
        for i in range(len(dims) - 1):
            p[f"{prefix}{i}_w"] = jax.random.normal(keys[k], (dims[i], dims[i + 1])) * np.sqrt(1.0 / dims[i])
            p[f"{prefix}{i}_b"] = jnp.zeros((dims[i + 1],))
            k += 1
    p["mean"] = jnp.zeros((IN_DIM,))
    p["std"] = jnp.ones((IN_DIM,))
    return p


def _mlp(p, prefix, x):
    n = sum(1 for k in p if k.startswith(prefix) and k.endswith("_w"))
    for i in range(n):
        x = x @ p[f"{prefix}{i}_w"] + p[f"{prefix}{i}_b"]
        if i < n - 1:
            x = jax.nn.silu(x)
    return x


def bound(z):
    """Encoder output -> (-1, 15/16 + 1/32): FSQ's even-level bound, scaled to the k/16 grid."""
    return (15.5 * jnp.tanh(z) - 0.5) / motion_tokens.LEVEL_SCALE


def encode_continuous(p, window):
    """(..., WINDOW, 35) -> pre-quantisation token values (..., 64)."""
    x = window.reshape(window.shape[:-2] + (IN_DIM,))
    x = (x - p["mean"]) / p["std"]
    return bound(_mlp(p, "enc", x))


def encode(p, window):
    """(..., WINDOW, 35) -> token (..., 64) on the FSQ grid."""
    return motion_tokens.quantize(encode_continuous(p, window))


def decode(p, token):
    """token (..., 64) -> window (..., WINDOW, 35)."""
    if token.shape[-1] != TOKEN_DIM:
        raise ValueError(f"motion token must have {TOKEN_DIM} values (2 x 32), got shape {tuple(token.shape)}")
    x = _mlp(p, "dec", token) * p["std"] + p["mean"]
    return x.reshape(token.shape[:-1] + (WINDOW, FRAME_DIM))


def straight_through(z):
    return z + jax.lax.stop_gradient(motion_tokens.quantize(z) - z)


def save(p, path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **{k: np.asarray(v, np.float32) for k, v in p.items()})


def load(path=None) -> dict:
    """Load tokenizer params (default: the committed envs/assets/motion_tokenizer.npz)."""
    path = Path(path or DEFAULT_WEIGHTS)
    if not path.exists():
        raise FileNotFoundError(f"motion tokenizer weights {path} not found; train them with "
                                f"`python -m experiments.train_tokenizer --out {path}`")
    with np.load(path) as f:
        return {k: jnp.asarray(f[k]) for k in f.files}


# ------------------------------------------------------------------------------------- training
def joint_rmse(p, windows) -> float:
    """Round-trip joint RMSE (rad) over all frames of ``windows`` (N, WINDOW, 35)."""
    rec = decode(p, encode(p, jnp.asarray(windows)))
    return float(jnp.sqrt(jnp.mean((rec[..., 6:] - windows[..., 6:]) ** 2)))


def train(train_windows: np.ndarray, *, steps: int = 3000, batch: int = 512, lr: float = 2e-3, seed: int = 0,
          hidden=HIDDEN, log_every: int = 500, progress=None):
    """Fit the FSQ autoencoder (Adam + cosine decay, normalised MSE with straight-through rounding)."""
    import optax

    x = np.asarray(train_windows, np.float32).reshape(len(train_windows), IN_DIM)
    p = init_params(jax.random.PRNGKey(seed), hidden)
    p["mean"] = jnp.asarray(x.mean(0))
    p["std"] = jnp.asarray(np.maximum(x.std(0), 1e-3))
    # joints weigh more: they are what the PD tracks and what the round-trip test measures in rad
    w = np.ones((WINDOW, FRAME_DIM), np.float32)
    w[:, 6:] = 2.0
    w = jnp.asarray(w.reshape(-1))
    frozen = {"mean": p.pop("mean"), "std": p.pop("std")}
    opt = optax.adamw(optax.cosine_decay_schedule(lr, steps, alpha=0.02), weight_decay=1e-5)
    state = opt.init(p)

    def loss_fn(p, xb, key):
        full = {**p, **frozen}
        xn = (xb - full["mean"]) / full["std"]
        z = bound(_mlp(full, "enc", xn))
        # small uniform dither before rounding makes the decoder robust to neighbouring codes
        z = z + jax.random.uniform(key, z.shape, minval=-0.1, maxval=0.1) / motion_tokens.LEVEL_SCALE
        y = _mlp(full, "dec", straight_through(z))
        return jnp.mean(w * (y - xn) ** 2)

    @jax.jit
    def step(p, state, xb, key):
        loss, g = jax.value_and_grad(loss_fn)(p, xb, key)
        upd, state = opt.update(g, state, p)
        return optax.apply_updates(p, upd), state, loss

    rng = np.random.default_rng(seed)
    key = jax.random.PRNGKey(seed + 1)
    it = range(steps) if progress is None else progress(range(steps))
    for i in it:
        idx = rng.integers(0, len(x), batch)
        key, sub = jax.random.split(key)
        p, state, loss = step(p, state, jnp.asarray(x[idx]), sub)
        if log_every and (i % log_every == 0 or i == steps - 1):
            print(f"step {i:5d} loss {float(loss):.5f}", flush=True)
    return {**p, **frozen}
