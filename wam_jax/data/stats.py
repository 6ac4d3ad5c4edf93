"""Normalisation statistics: one streaming pass over parquet columns (no video decode).

Per dim: count, min, max, mean, std, q01, q99. Mean/std use float64 running sums; q01/q99 come from a
per-dim histogram (``bins`` bins over [min, max]) that is re-binned when new data widens the range, so
memory does not grow with the dataset. The result for a dataset is ``{column: KeyStats}``; stats of
several datasets of one embodiment merge with global min/max, count-weighted moments and min/max mixing
of the quantiles (GR00T's ``percentile_mixing_method="min_max"``).

JSON layout (``save_norm_stats`` / ``load_norm_stats``; also stored in every checkpoint)::

    {"format": "wam_jax.norm_stats/1",
     "embodiments": {"g1_sim": {"observation.state": {"count": N, "min": [...], "max": [...], "mean": [...],
                                                      "std": [...], "q01": [...], "q99": [...]}, ...}}}
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

FORMAT = "wam_jax.norm_stats/1"
STATS_FILE = "wam_stats.json"  # written by experiments.compute_stats into DATASET/meta/


@dataclass(frozen=True)
class KeyStats:
    count: int
    min: np.ndarray
    max: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    q01: np.ndarray
    q99: np.ndarray

    def to_json(self) -> dict:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(self).items()}

    @staticmethod
    def from_json(d: dict, where: str = "") -> KeyStats:
        missing = [k for k in ("count", "min", "max", "mean", "std", "q01", "q99") if k not in d]
        if missing:
            raise ValueError(f"norm stats {where}: missing fields {missing}")
        return KeyStats(int(d["count"]), *(np.asarray(d[k], np.float64) for k in ("min", "max", "mean", "std",
                                                                                  "q01", "q99")))


class RunningStats:
    """Streaming per-dim statistics of (n, dim) batches."""

    def __init__(self, bins: int = 5000):
        self.bins = bins
        self.count = 0
        self.dim = None

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64)
        x = x.reshape(len(x), -1) if x.ndim != 2 else x
        if len(x) == 0:
            return
        if not np.all(np.isfinite(x)):
            bad = np.argwhere(~np.isfinite(x))[0]
            raise ValueError(f"non-finite value at row {bad[0]}, dim {bad[1]}")
        if self.dim is None:
            self.dim = x.shape[1]
            self.sum = np.zeros(self.dim)
            self.sumsq = np.zeros(self.dim)
            self.lo = x.min(0)
            self.hi = x.max(0)
            self.hist = np.zeros((self.dim, self.bins))
        elif x.shape[1] != self.dim:
            raise ValueError(f"dimension changed from {self.dim} to {x.shape[1]}")
        self.count += len(x)
        self.sum += x.sum(0)
        self.sumsq += (x * x).sum(0)
        lo, hi = np.minimum(self.lo, x.min(0)), np.maximum(self.hi, x.max(0))
        if np.any(lo < self.lo) or np.any(hi > self.hi):
            self._rebin(lo, hi)
        for d in range(self.dim):
            self.hist[d] += self._histogram(x[:, d], self.lo[d], self.hi[d])

    def _histogram(self, v, lo, hi):
        if hi <= lo:
            h = np.zeros(self.bins)
            h[0] = len(v)
            return h
        idx = np.clip(((v - lo) / (hi - lo) * self.bins).astype(np.int64), 0, self.bins - 1)
        return np.bincount(idx, minlength=self.bins).astype(np.float64)

    def _rebin(self, lo, hi):
        """Move old counts (at their bin centres) into bins over the wider range."""
        for d in range(self.dim):
            if lo[d] == self.lo[d] and hi[d] == self.hi[d]:
                continue
            old_lo, old_hi = self.lo[d], self.hi[d]
            width = (old_hi - old_lo) / self.bins
            centres = old_lo + (np.arange(self.bins) + 0.5) * width if old_hi > old_lo else np.full(self.bins, old_lo)
            if hi[d] > lo[d]:
                idx = np.clip(((centres - lo[d]) / (hi[d] - lo[d]) * self.bins).astype(np.int64), 0, self.bins - 1)
            else:
                idx = np.zeros(self.bins, np.int64)
            self.hist[d] = np.bincount(idx, weights=self.hist[d], minlength=self.bins)
        self.lo, self.hi = lo, hi

    def _quantile(self, q: float) -> np.ndarray:
        out = np.empty(self.dim)
        for d in range(self.dim):
            c = np.cumsum(self.hist[d])
            k = int(np.searchsorted(c, q * c[-1], side="left"))
            width = (self.hi[d] - self.lo[d]) / self.bins
            out[d] = self.lo[d] + (min(k, self.bins - 1) + 0.5) * width if width > 0 else self.lo[d]
        return np.clip(out, self.lo, self.hi)

    def result(self) -> KeyStats:
        if self.count == 0:
            raise ValueError("no data")
        mean = self.sum / self.count
        var = np.maximum(self.sumsq / self.count - mean**2, 0.0)
        return KeyStats(self.count, self.lo.copy(), self.hi.copy(), mean, np.sqrt(var),
                        self._quantile(0.01), self._quantile(0.99))


def compute_dataset_stats(ds, keys=None) -> dict[str, KeyStats]:
    """Stats of every float column (or ``keys``) of a :class:`~wam_jax.data.lerobot.LeRobotDataset`,
    read from parquet only."""
    from wam_jax.data.lerobot import INDEX_COLUMNS

    if keys is None:
        keys = [k for k, v in ds.features.items()
                if v.get("dtype") in ("float32", "float64", "float16") and k not in INDEX_COLUMNS]
    running = {k: RunningStats() for k in keys}
    for e in ds.episodes:
        cols = ds.episode_columns(e.index, keys)
        for k in keys:
            try:
                running[k].update(cols[k])
            except ValueError as err:
                raise ValueError(f"dataset {ds.root}: episode {e.index}, column {k!r}: {err}") from err
    return {k: r.result() for k, r in running.items()}


def merge_stats(items: list[KeyStats]) -> KeyStats:
    """Combine stats of several datasets of one embodiment (global min/max; q01 = min, q99 = max)."""
    if len(items) == 1:
        return items[0]
    n = np.array([s.count for s in items], np.float64)
    w = n / n.sum()
    mean = sum(wi * s.mean for wi, s in zip(w, items, strict=True))
    var = sum(wi * (s.std**2 + (s.mean - mean) ** 2) for wi, s in zip(w, items, strict=True))
    return KeyStats(int(n.sum()), np.min([s.min for s in items], 0), np.max([s.max for s in items], 0), mean,
                    np.sqrt(var), np.min([s.q01 for s in items], 0), np.max([s.q99 for s in items], 0))


def warn_degenerate(stats: dict[str, KeyStats], where: str) -> list[str]:
    """Messages for dims whose range is (near) zero: min-max maps them to 0 (constant features)."""
    msgs = []
    for k, s in stats.items():
        flat = np.nonzero((s.max - s.min) < 1e-8)[0]
        if len(flat):
            msgs.append(f"{where} {k}: dims {flat.tolist()[:10]} are constant (normalised to 0)")
    return msgs


def stats_to_json(stats: dict[str, dict[str, KeyStats]]) -> dict:
    return {"format": FORMAT, "embodiments": {e: {k: s.to_json() for k, s in d.items()} for e, d in stats.items()}}


def stats_from_json(d: dict, where: str = "norm stats") -> dict[str, dict[str, KeyStats]]:
    if d.get("format") != FORMAT:
        raise ValueError(f"{where}: format {d.get('format')!r} is not {FORMAT!r}")
    return {e: {k: KeyStats.from_json(s, f"{where} {e}/{k}") for k, s in keys.items()}
            for e, keys in d["embodiments"].items()}


def save_norm_stats(path: str | Path, stats: dict[str, dict[str, KeyStats]]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(stats_to_json(stats), indent=1))
    return path


def load_norm_stats(path: str | Path) -> dict[str, dict[str, KeyStats]]:
    """``{embodiment: {column: KeyStats}}`` from a stats JSON (a checkpoint's norm_stats.json or the
    output of ``python -m experiments.compute_stats``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"norm stats file {path} does not exist; write it with "
                                "`python -m experiments.compute_stats DATASET`")
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"norm stats file {path} is not valid JSON ({e})") from e
    return stats_from_json(d, str(path))


def dataset_stats_cached(ds, embodiment: str) -> dict[str, KeyStats]:
    """Stats of ``ds``: from ``meta/wam_stats.json`` when it is current (same total frames), else computed."""
    p = ds.root / "meta" / STATS_FILE
    if p.is_file():
        d = json.loads(p.read_text())
        if d.get("total_frames") == ds.num_frames and d.get("format") == FORMAT:
            loaded = stats_from_json(d, str(p))
            if embodiment in loaded:
                return loaded[embodiment]
    return compute_dataset_stats(ds)


def main_compute_stats(dataset, *, embodiment: str | None = None, out=None):
    """What ``python -m experiments.compute_stats`` does: stats of every float column of ``dataset``,
    written as JSON under ``{embodiment: {column: stats}}`` plus the dataset's total frame count."""
    from wam_jax.data.lerobot import LeRobotDataset

    ds = LeRobotDataset(dataset)
    emb = embodiment or ds.embodiment or ds.name
    stats = compute_dataset_stats(ds)
    if not stats:
        raise ValueError(f"dataset {ds.root}: no float columns to compute statistics of")
    d = stats_to_json({emb: stats})
    d["total_frames"] = ds.num_frames
    d["dataset"] = str(ds.root)
    path = Path(out) if out else ds.root / "meta" / STATS_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(d, indent=1))
    return path, stats, warn_degenerate(stats, f"dataset {ds.root}")
