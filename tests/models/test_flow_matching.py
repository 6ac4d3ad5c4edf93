"""Flow-matching utilities: Euler exactness, Beta time moments, buckets, masked loss, repeats."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wam_jax import flow


def test_euler_exact_on_constant_field():
    # dx/dt = c integrated from t=1 to 0 gives x0 = x1 - c exactly, for any number of steps.
    rng = np.random.default_rng(0)
    x1 = jnp.asarray(rng.normal(size=(3, 16, 66)), jnp.float32)
    c = jnp.asarray(rng.normal(size=(3, 16, 66)), jnp.float32)
    seen_t = []

    def vf(x, t):
        seen_t.append(np.asarray(t))
        return c

    for n in (1, 4, 7):
        seen_t.clear()
        out = flow.euler_sample(vf, x1, n)
        np.testing.assert_allclose(out, x1 - c, atol=1e-5)
        np.testing.assert_allclose([s[0] for s in seen_t], [1 - i / n for i in range(n)], atol=1e-7)
        assert seen_t[0].shape == (3,)


def test_euler_recovers_data_for_linear_path():
    # With the exact velocity of the straight path (v = eps - x0), Euler lands on x0 exactly.
    rng = np.random.default_rng(1)
    x0 = jnp.asarray(rng.normal(size=(2, 5)), jnp.float32)
    eps = jnp.asarray(rng.normal(size=(2, 5)), jnp.float32)
    out = flow.euler_sample(lambda x, t: flow.velocity_target(x0, eps), eps, 4)
    np.testing.assert_allclose(out, x0, atol=1e-5)
    # interpolate is the path: t=1 -> eps, t=0 -> x0
    np.testing.assert_allclose(flow.interpolate(x0, eps, jnp.ones(2)), eps, atol=1e-6)
    np.testing.assert_allclose(flow.interpolate(x0, eps, jnp.zeros(2)), x0, atol=1e-6)
    mid = flow.interpolate(x0, eps, jnp.asarray([0.25, 0.75]))
    np.testing.assert_allclose(mid[0], 0.75 * x0[0] + 0.25 * eps[0], atol=1e-6)


def test_beta_time_moments_and_bucket_range():
    t = np.asarray(flow.sample_motion_time(jax.random.PRNGKey(0), (200_000,)))
    assert t.min() >= 0.0 and t.max() <= 1.0
    # u ~ Beta(1.5, 1): E[u] = 0.6, Var[u] = a b / ((a+b)^2 (a+b+1)) = 1.5 / (6.25 * 3.5); t = min(u/0.999, 1)
    u_mean, u_var = 0.6, 1.5 / (6.25 * 3.5)
    assert abs(t.mean() - u_mean / 0.999) < 3e-3
    assert abs(t.var() - u_var / 0.999**2) < 2e-3
    # the clip only touches the top 0.1% of the u-range
    assert 0 < np.mean(t == 1.0) < 0.01
    b = np.asarray(flow.time_bucket(jnp.asarray(t)))
    assert b.dtype == np.int32 and b.min() >= 0 and b.max() <= 1000
    np.testing.assert_array_equal(np.asarray(flow.time_bucket(jnp.asarray([0.0, 0.25, 0.7509, 1.0, 1.2]))),
                                  [0, 250, 750, 1000, 1000])


def test_masked_mse_global_mean():
    pred = jnp.asarray([[1.0, 2.0, 100.0], [3.0, 0.0, -50.0]])
    tgt = jnp.zeros_like(pred)
    mask = jnp.asarray([[True, True, False], [True, True, False]])
    assert float(flow.masked_mse(pred, tgt, mask)) == pytest.approx((1 + 4 + 9 + 0) / 4)
    assert float(flow.masked_mse(pred, tgt, jnp.zeros_like(mask))) == 0.0


def test_repeat_batch_order():
    x = jnp.arange(6).reshape(3, 2)
    r = flow.repeat_batch({"a": x, "none": None}, 3)
    np.testing.assert_array_equal(r["a"][:, 0], [0, 0, 0, 2, 2, 2, 4, 4, 4])
    assert r["none"] is None
    with pytest.raises(ValueError, match="repeated_diffusion_steps"):
        flow.repeat_batch(x, 0)
