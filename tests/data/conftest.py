"""Shared fixtures of the data tests: small datasets written once per session."""

from __future__ import annotations

import pytest

from wam_jax.data.synthetic import write_default_datasets


@pytest.fixture(scope="session")
def default_data(tmp_path_factory):
    """The default datasets (stage1, stage2/{g1_sim,arm7_sim}, stage3), small: 4 episodes x 40 frames."""
    root = tmp_path_factory.mktemp("default_data")
    write_default_datasets(root, size=32, episodes=4, length=40, seed=1)
    return root


@pytest.fixture(scope="session")
def tiny_cfg(default_data):
    """The tiny preset pointed at the fixture datasets (32x32 frames)."""
    from dataclasses import replace

    from wam_jax import configs

    cfg = configs.tiny()
    return replace(
        cfg,
        model=replace(cfg.model, wam=replace(cfg.model.wam, image_size=32)),
        data=replace(cfg.data, dataset=str(default_data / "stage3"), stage1_dataset=str(default_data / "stage1"),
                     stage2_dataset=str(default_data / "stage2"), num_threads=2),
    )
