"""Weighted dataset mixtures: the paper's stage-1 preset, the sqrt(#episodes) rule, stage-2 tags.

A :class:`Source` is one LeRobot dataset root with a weight, a domain and (for stages 2/3) an embodiment
tag. Weights of a mixture sum to 1. The paper's stage-1 table (``PAPER_STAGE1``) gives nine sources in
three domains (human 0.30, G1-class humanoid 0.50, other real robots 0.20); inside each domain the paper
allocates by sqrt(#episodes), which :func:`sqrt_episode_weights` reproduces for any list of sources.
Paths are bound by the user (``DataConfig.mixture_sources`` = ``("SOURCE=PATH", ...)`` or
``DataConfig.mixture_root/<slug>``); a source without an existing path is an error naming it.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path


@dataclass(frozen=True)
class Source:
    name: str
    path: str
    weight: float
    domain: str = "default"
    embodiment: str | None = None  # tag; None = from meta/info.json or DataConfig.embodiment
    slug: str = ""


# (name, slug, embodiment description, weight, domain) -- paper Table "Stage 1 video-pretraining mixture".
PAPER_STAGE1: tuple[tuple[str, str, str, float, str], ...] = (
    ("EgoDex", "egodex", "Human (egocentric)", 0.300, "human"),
    ("GR00T-X-Embodiment-Sim (GR1)", "gr00t_x_embodiment_sim_gr1", "Fourier GR1 (sim)", 0.255, "humanoid"),
    ("RoboCOIN (G1edu/Galbot/Leju)", "robocoin_g1edu_galbot_leju", "G1edu/Galbot/Leju", 0.080, "humanoid"),
    ("GR00T-Teleop-GR1-Robot", "gr00t_teleop_gr1_robot", "Fourier GR1 (real)", 0.071, "humanoid"),
    ("Humanoid-Everyday", "humanoid_everyday", "Unitree G1", 0.047, "humanoid"),
    ("UnifoLM-WBT", "unifolm_wbt", "Unitree G1 (WBT)", 0.023, "humanoid"),
    ("PSI-Real", "psi_real", "Unitree G1", 0.013, "humanoid"),
    ("PSI-Simple", "psi_simple", "Unitree G1", 0.011, "humanoid"),
    ("RoboCOIN (R1_Lite + RMC-AIDA-L)", "robocoin_r1_lite_rmc_aida_l", "R1_Lite, AIDA-L", 0.200, "other_robots"),
)
PAPER_STAGE1_DOMAINS = {"human": 0.30, "humanoid": 0.50, "other_robots": 0.20}


def parse_bindings(bindings) -> dict[str, str]:
    """``("SOURCE=PATH", ...)`` -> {source: path}; source is a name or a slug."""
    out = {}
    for b in bindings:
        name, sep, path = b.partition("=")
        if not sep or not name.strip() or not path.strip():
            raise ValueError(f"mixture source binding {b!r} must look like 'SOURCE=PATH'")
        out[name.strip()] = path.strip()
    return out


def paper_stage1_mixture(bindings: dict[str, str] | None = None, root: str = "", *, check: bool = True) -> list[Source]:
    """The paper's stage-1 mixture with each source bound to a path (by name or slug in ``bindings``,
    else ``root/<slug>``). With ``check`` a source whose path does not exist raises, naming it."""
    bindings = dict(bindings or {})
    known = {n for n, *_ in PAPER_STAGE1} | {s for _, s, *_ in PAPER_STAGE1}
    unknown = sorted(set(bindings) - known)
    if unknown:
        raise ValueError(f"paper_stage1 mixture: unknown sources {unknown}; sources are "
                         f"{[s for _, s, *_ in PAPER_STAGE1]}")
    out, missing = [], []
    for name, slug, _emb, w, dom in PAPER_STAGE1:
        path = bindings.get(name) or bindings.get(slug) or (str(Path(root) / slug) if root else "")
        if check and (not path or not (Path(path) / "meta" / "info.json").is_file()):
            missing.append(f"{name} (slug {slug}): " + (f"{path} has no meta/info.json" if path else "no path bound"))
        out.append(Source(name, path, w, dom, None, slug))
    if missing:
        raise FileNotFoundError(
            "paper_stage1 mixture: sources without a dataset:\n  " + "\n  ".join(missing) +
            "\nBind each with --data.mixture-sources 'SLUG=/path/to/lerobot_dataset' ... or put them under "
            "--data.mixture-root DIR as DIR/<slug>/")
    return out


def sqrt_episode_weights(episodes: dict[str, int], domains: dict[str, str] | None = None,
                         budgets: dict[str, float] | None = None) -> dict[str, float]:
    """Per-source weights: each domain gets its budget (equal budgets if none given), split inside the
    domain proportionally to sqrt(#episodes). Returns {source: weight}, summing to 1."""
    if not episodes:
        raise ValueError("sqrt_episode_weights: no sources")
    for k, n in episodes.items():
        if n <= 0:
            raise ValueError(f"source {k!r} has {n} episodes; a mixture source needs at least one")
    domains = domains or {k: "default" for k in episodes}
    doms = sorted(set(domains[k] for k in episodes))
    if budgets is None:
        budgets = {d: 1.0 / len(doms) for d in doms}
    missing = [d for d in doms if d not in budgets]
    if missing:
        raise ValueError(f"sqrt_episode_weights: no budget for domains {missing}")
    total_budget = sum(budgets[d] for d in doms)
    out = {}
    for d in doms:
        members = [k for k in episodes if domains[k] == d]
        z = sum(math.sqrt(episodes[k]) for k in members)
        for k in members:
            out[k] = budgets[d] / total_budget * math.sqrt(episodes[k]) / z
    return out


def _num_episodes(path: str) -> int:
    info = json.loads((Path(path) / "meta" / "info.json").read_text())
    return int(info.get("total_episodes", 0))


def with_sqrt_weights(sources: list[Source], budgets: dict[str, float] | None = None) -> list[Source]:
    """Replace the weights of ``sources`` by the sqrt(#episodes) rule (episode counts from info.json)."""
    w = sqrt_episode_weights({s.name: _num_episodes(s.path) for s in sources}, {s.name: s.domain for s in sources},
                             budgets)
    return [replace(s, weight=w[s.name]) for s in sources]


def is_dataset(path: str | Path) -> bool:
    return (Path(path) / "meta" / "info.json").is_file()


def sources_from_path(path: str | Path, *, stage: int) -> list[Source]:
    """A dataset root -> one source; a folder of dataset roots -> one source each (sqrt(#episodes)
    weights in one domain, embodiment tags from each meta/info.json). Missing path: an error naming it."""
    p = Path(path)
    if is_dataset(p):
        return [Source(p.name, str(p), 1.0)]
    if not p.is_dir():
        raise FileNotFoundError(f"stage {stage} dataset {p} does not exist; build the default data with "
                                "`python -m experiments.make_default_data --out data/default` or point "
                                f"--data.{'stage1_dataset' if stage == 1 else 'stage2_dataset' if stage == 2 else 'dataset'} "
                                "at a LeRobot dataset")
    subs = sorted(d for d in p.iterdir() if is_dataset(d))
    if not subs:
        raise FileNotFoundError(f"stage {stage} dataset {p}: neither a LeRobot dataset (meta/info.json) nor a "
                                "folder of LeRobot datasets")
    srcs = []
    for d in subs:
        info = json.loads((d / "meta" / "info.json").read_text())
        srcs.append(Source(d.name, str(d), 1.0, "default", info.get("embodiment")))
    return with_sqrt_weights(srcs)


def resolve_sources(data_cfg, stage: int) -> list[Source]:
    """The sources a stage trains on, from DataConfig (mixture preset, or the stage's dataset path)."""
    if stage == 1 and data_cfg.mixture:
        if data_cfg.mixture != "paper_stage1":
            raise ValueError(f"unknown mixture preset {data_cfg.mixture!r}; available: ['paper_stage1']")
        return paper_stage1_mixture(parse_bindings(data_cfg.mixture_sources), data_cfg.mixture_root)
    path = {1: data_cfg.stage1_dataset, 2: data_cfg.stage2_dataset, 3: data_cfg.dataset}[stage]
    return sources_from_path(path, stage=stage)
