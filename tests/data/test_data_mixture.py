"""Mixtures: the paper's stage-1 preset, the sqrt(#episodes) rule, stage-2 tags, missing sources."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from wam_jax.data.mixture import (
    PAPER_STAGE1,
    PAPER_STAGE1_DOMAINS,
    paper_stage1_mixture,
    parse_bindings,
    sources_from_path,
    sqrt_episode_weights,
)
from wam_jax.data.synthetic import write_g1_dataset


def test_paper_stage1_table():
    assert len(PAPER_STAGE1) == 9
    assert math.isclose(sum(w for *_, w, _ in PAPER_STAGE1), 1.0, abs_tol=1e-9)
    by_dom = {}
    for *_, w, d in PAPER_STAGE1:
        by_dom[d] = by_dom.get(d, 0) + w
    assert {d: round(v, 6) for d, v in by_dom.items()} == PAPER_STAGE1_DOMAINS == \
        {"human": 0.30, "humanoid": 0.50, "other_robots": 0.20}
    weights = {n: w for n, _, _, w, _ in PAPER_STAGE1}
    assert weights["EgoDex"] == 0.300 and weights["GR00T-X-Embodiment-Sim (GR1)"] == 0.255
    assert weights["PSI-Simple"] == 0.011 and weights["RoboCOIN (R1_Lite + RMC-AIDA-L)"] == 0.200


def test_sqrt_rule():
    eps = {"a": 100, "b": 400, "c": 9, "d": 16, "e": 1}
    dom = {"a": "x", "b": "x", "c": "y", "d": "y", "e": "z"}
    w = sqrt_episode_weights(eps, dom, {"x": 0.5, "y": 0.3, "z": 0.2})
    assert math.isclose(sum(w.values()), 1.0)
    np.testing.assert_allclose([w["a"], w["b"]], [0.5 * 10 / 30, 0.5 * 20 / 30])
    np.testing.assert_allclose([w["c"], w["d"]], [0.3 * 3 / 7, 0.3 * 4 / 7])
    assert math.isclose(w["e"], 0.2)
    # one domain, no budgets: plain sqrt proportion
    w1 = sqrt_episode_weights({"a": 4, "b": 36})
    np.testing.assert_allclose([w1["a"], w1["b"]], [0.25, 0.75])
    with pytest.raises(ValueError, match="source 'z' has 0 episodes"):
        sqrt_episode_weights({"z": 0})
    with pytest.raises(ValueError, match=r"no budget for domains \['y'\]"):
        sqrt_episode_weights({"a": 1, "c": 1}, {"a": "x", "c": "y"}, {"x": 1.0})


def test_missing_source_is_named(tmp_path):
    root = tmp_path / "mix"
    write_g1_dataset(root / "egodex", episodes=1, length=20, size=16, video_only=True)
    with pytest.raises(FileNotFoundError) as e:
        paper_stage1_mixture({}, str(root))
    msg = str(e.value)
    assert "PSI-Real (slug psi_real)" in msg and "EgoDex" not in msg and "--data.mixture-sources" in msg
    with pytest.raises(ValueError, match=r"unknown sources \['EgoDexx'\]"):
        paper_stage1_mixture({"EgoDexx": "/x"})
    with pytest.raises(ValueError, match="must look like 'SOURCE=PATH'"):
        parse_bindings(["egodex"])


def test_paper_mixture_through_loader(tmp_path):
    """All nine sources bound (tiny datasets): the loader draws them with the paper's proportions."""
    from wam_jax import configs
    from wam_jax.data.loader import collect_prompts, make_iterator

    root = tmp_path / "mix"
    slugs = [s for _, s, *_ in PAPER_STAGE1]
    for i, s in enumerate(slugs):
        write_g1_dataset(root / s, episodes=1, length=17, size=16, video_only=True, seed=i)
    bindings = (f"egodex={root / 'egodex'}",)  # one explicit binding, the rest from mixture_root
    cfg = configs.tiny()
    cfg = replace(cfg, model=replace(cfg.model, wam=replace(cfg.model.wam, image_size=16)),
                  data=replace(cfg.data, mixture="paper_stage1", mixture_root=str(root), mixture_sources=bindings,
                               num_threads=1))
    from wam_jax.data.loader import stage_roots

    assert sorted(stage_roots(cfg, 1)) == sorted(str(root / s) for s in slugs)
    it = make_iterator(cfg, 1, collect_prompts(stage_roots(cfg, 1)), batch_size=50)
    got = {s["name"]: s["weight"] for s in it.info["sources"]}
    assert got == {n: w for n, _, _, w, _ in PAPER_STAGE1}
    b = next(it)
    assert b["frames"].shape == (50, 9, 16, 16, 3)


def test_stage2_folder_tags_and_sqrt(default_data):
    srcs = sources_from_path(default_data / "stage2", stage=2)
    assert {s.name: s.embodiment for s in srcs} == {"arm7_sim": "arm7_sim", "g1_sim": "g1_sim"}
    assert math.isclose(sum(s.weight for s in srcs), 1.0)  # equal episode counts -> equal weights
    assert all(math.isclose(s.weight, 0.5) for s in srcs)
