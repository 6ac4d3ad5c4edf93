"""LeRobot dataset writer: v2.1 (one parquet + one mp4 per episode) and v3.0 (episodes concatenated).

Used by the simulator to record demonstrations and by :mod:`wam_jax.data.synthetic`. Layouts are those
read by :mod:`wam_jax.data.lerobot` (and by the ``lerobot`` package for v3.0: tested).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from wam_jax.data.lerobot import DEFAULT_CHUNKS_SIZE, INDEX_COLUMNS, DatasetError
from wam_jax.data.video import encode_video


class LeRobotWriter:
    """Write a LeRobot v2.1 (default) or v3.0 dataset, episode by episode.

    ``add_episode(videos={key: uint8 (T,H,W,3)}, columns={key: (T,) or (T,d)}, task="...")``; features
    are inferred from the first episode (float columns stored as float32 lists, ints as int64).
    ``finalize()`` writes meta/ (info, episodes, tasks, per-episode and global stats).
    """

    def __init__(self, root: str | Path, *, fps: float, version: str = "v2.1", robot_type: str | None = None,
                 embodiment: str | None = None, modality: dict | None = None, lossless: bool = False,
                 codec: str = "libx264", overwrite: bool = False, chunks_size: int = DEFAULT_CHUNKS_SIZE):
        if version not in ("v2.1", "v3.0"):
            raise ValueError(f"LeRobotWriter writes v2.1 or v3.0, not {version!r}")
        self.root = Path(root)
        if self.root.exists():
            if not overwrite:
                raise DatasetError(f"dataset {self.root}: already exists; pass overwrite=True or choose "
                                   "another path")
            shutil.rmtree(self.root)
        (self.root / "meta").mkdir(parents=True)
        self.fps, self.version, self.robot_type, self.embodiment = float(fps), version, robot_type, embodiment
        self.modality, self.lossless, self.codec, self.chunks_size = modality, lossless, codec, chunks_size
        self.features: dict[str, dict] | None = None
        self.tasks: dict[str, int] = {}
        self.episodes: list[dict] = []
        self.total_frames = 0
        self._v3_tables: list[pa.Table] = []
        self._v3_video: dict[str, list[np.ndarray]] = {}

    def _infer_features(self, videos, columns) -> dict[str, dict]:
        feats = {}
        for k, v in videos.items():
            t, h, w, c = v.shape
            feats[k] = {"dtype": "video", "shape": [h, w, c], "names": ["height", "width", "channels"],
                        "info": {"video.fps": self.fps, "video.height": h, "video.width": w, "video.channels": c,
                                 "video.codec": "h264", "video.pix_fmt": "rgb24" if self.lossless else "yuv420p",
                                 "video.is_depth_map": False, "has_audio": False}}
        for k, v in columns.items():
            v = np.asarray(v)
            dtype = "float32" if np.issubdtype(v.dtype, np.floating) else (
                "bool" if v.dtype == np.bool_ else "int64")
            feats[k] = {"dtype": dtype, "shape": [int(v.shape[1]) if v.ndim == 2 else 1], "names": None}
        for k, dt in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                      ("index", "int64"), ("task_index", "int64")):
            feats[k] = {"dtype": dt, "shape": [1], "names": None}
        return feats

    def add_episode(self, *, videos: dict[str, np.ndarray], columns: dict[str, np.ndarray], task: str) -> int:
        lengths = {k: len(v) for k, v in {**videos, **columns}.items()}
        if len(set(lengths.values())) != 1:
            raise DatasetError(f"dataset {self.root}: episode {len(self.episodes)} has inconsistent lengths "
                               f"{lengths}; every video and column needs one row per frame")
        n = next(iter(lengths.values()))
        if n == 0:
            raise DatasetError(f"dataset {self.root}: episode {len(self.episodes)} is empty")
        if self.features is None:
            self.features = self._infer_features(videos, columns)
        expected = {k for k, v in self.features.items() if k not in INDEX_COLUMNS}
        if set(videos) | set(columns) != expected:
            raise DatasetError(f"dataset {self.root}: episode {len(self.episodes)} keys "
                               f"{sorted(set(videos) | set(columns))} differ from the first episode's {sorted(expected)}")
        ep = len(self.episodes)
        tidx = self.tasks.setdefault(task, len(self.tasks))
        arrays, fields = [], []
        for k, v in columns.items():
            v = np.asarray(v)
            spec = self.features[k]
            if spec["dtype"] == "float32":
                v2 = v.astype(np.float32).reshape(n, -1)
                if v2.shape[1] != spec["shape"][0]:
                    raise DatasetError(f"dataset {self.root}: episode {ep} column {k!r} has {v2.shape[1]} dims, "
                                       f"first episode had {spec['shape'][0]}")
                arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(v2.reshape(-1)), v2.shape[1])
                              if self.version == "v3.0" else
                              pa.array(list(v2), type=pa.list_(pa.float32())))
            else:
                arrays.append(pa.array(v.reshape(n)))
            fields.append(k)
        base = self.total_frames
        for k, v in (("timestamp", (np.arange(n) / self.fps).astype(np.float32)),
                     ("frame_index", np.arange(n, dtype=np.int64)),
                     ("episode_index", np.full(n, ep, np.int64)),
                     ("index", np.arange(base, base + n, dtype=np.int64)),
                     ("task_index", np.full(n, tidx, np.int64))):
            arrays.append(pa.array(v))
            fields.append(k)
        table = pa.Table.from_arrays(arrays, names=fields)
        chunk = ep // self.chunks_size
        rec = {"episode_index": ep, "tasks": [task], "length": n,
               "stats": _episode_stats(columns, videos, n, self.fps)}
        if self.version == "v2.1":
            path = self.root / f"data/chunk-{chunk:03d}/episode_{ep:06d}.parquet"
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, path)
            for k, v in videos.items():
                encode_video(self.root / f"videos/chunk-{chunk:03d}/{k}/episode_{ep:06d}.mp4", v, self.fps,
                             lossless=self.lossless, codec=self.codec)
        else:
            self._v3_tables.append(table)
            for k, v in videos.items():
                self._v3_video.setdefault(k, []).append(np.asarray(v))
            rec["dataset_from_index"], rec["dataset_to_index"] = base, base + n
        self.episodes.append(rec)
        self.total_frames += n
        return ep

    def finalize(self) -> Path:
        if not self.episodes:
            raise DatasetError(f"dataset {self.root}: no episodes were added")
        info = {
            "codebase_version": self.version, "robot_type": self.robot_type,
            "total_episodes": len(self.episodes), "total_frames": self.total_frames,
            "total_tasks": len(self.tasks), "chunks_size": self.chunks_size, "fps": self.fps,
            "splits": {"train": f"0:{len(self.episodes)}"}, "features": self.features,
        }
        if self.embodiment:
            info["embodiment"] = self.embodiment
        has_video = any(v["dtype"] == "video" for v in self.features.values())
        meta = self.root / "meta"
        if self.version == "v2.1":
            info.update(total_chunks=(len(self.episodes) - 1) // self.chunks_size + 1,
                        total_videos=len(self.episodes) * sum(v["dtype"] == "video" for v in self.features.values()),
                        data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
                        video_path="videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
                        if has_video else None)
            with open(meta / "episodes.jsonl", "w") as f:
                for e in self.episodes:
                    f.write(json.dumps({"episode_index": e["episode_index"], "tasks": e["tasks"],
                                        "length": e["length"]}) + "\n")
            with open(meta / "episodes_stats.jsonl", "w") as f:
                for e in self.episodes:
                    f.write(json.dumps({"episode_index": e["episode_index"], "stats": e["stats"]}) + "\n")
            with open(meta / "tasks.jsonl", "w") as f:
                for t, i in self.tasks.items():
                    f.write(json.dumps({"task_index": i, "task": t}) + "\n")
        else:
            self._finalize_v3(info, has_video)
        (meta / "info.json").write_text(json.dumps(info, indent=2))
        if self.modality is not None:
            (meta / "modality.json").write_text(json.dumps(self.modality, indent=2))
        (meta / "stats.json").write_text(json.dumps(_merge_episode_stats([e["stats"] for e in self.episodes])))
        return self.root

    def _finalize_v3(self, info: dict, has_video: bool) -> None:
        info.update(data_path="data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
                    video_path="videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
                    if has_video else None, data_files_size_in_mb=100, video_files_size_in_mb=500)
        data = self.root / "data/chunk-000/file-000.parquet"
        data.parent.mkdir(parents=True)
        pq.write_table(pa.concat_tables(self._v3_tables), data)
        rows = []
        for e in self.episodes:
            r = {"episode_index": e["episode_index"], "tasks": e["tasks"], "length": e["length"],
                 "data/chunk_index": 0, "data/file_index": 0,
                 "dataset_from_index": e["dataset_from_index"], "dataset_to_index": e["dataset_to_index"]}
            rows.append(r)
        for k, clips in self._v3_video.items():
            encode_video(self.root / f"videos/{k}/chunk-000/file-000.mp4", np.concatenate(clips), self.fps,
                         lossless=self.lossless, codec=self.codec)
            t0 = 0.0
            for r, clip in zip(rows, clips, strict=True):
                r[f"videos/{k}/chunk_index"], r[f"videos/{k}/file_index"] = 0, 0
                r[f"videos/{k}/from_timestamp"] = t0
                t0 += len(clip) / self.fps
                r[f"videos/{k}/to_timestamp"] = t0
        ep_file = self.root / "meta/episodes/chunk-000/file-000.parquet"
        ep_file.parent.mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(rows), ep_file)
        tasks = sorted(self.tasks.items(), key=lambda kv: kv[1])
        table = pa.table({"task_index": pa.array([i for _, i in tasks], pa.int64()), "task": [t for t, _ in tasks]})
        # lerobot reads this with pandas and expects the task string as the DataFrame index
        pandas_meta = {"index_columns": ["task"], "column_indexes": [
            {"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
             "metadata": {"encoding": "UTF-8"}}], "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None}],
            "attributes": {}, "creator": {"library": "pyarrow", "version": pa.__version__}}
        table = table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
        pq.write_table(table, self.root / "meta/tasks.parquet")


def _episode_stats(columns: dict, videos: dict, n: int, fps: float) -> dict:
    """Per-episode min/max/mean/std/count (LeRobot's episodes_stats layout; images as (3,1,1) in [0,1])."""
    out = {}
    for k, v in columns.items():
        v = np.asarray(v, dtype=np.float64).reshape(n, -1)
        out[k] = {"min": v.min(0).tolist(), "max": v.max(0).tolist(), "mean": v.mean(0).tolist(),
                  "std": v.std(0).tolist(), "count": [n]}
    for k, v in videos.items():
        x = np.asarray(v[:: max(1, n // 16)], dtype=np.float64) / 255.0  # subsample frames like LeRobot
        per = x.reshape(-1, 3)
        out[k] = {s: np.asarray(f(per, 0)).reshape(3, 1, 1).tolist()
                  for s, f in (("min", np.min), ("max", np.max), ("mean", np.mean), ("std", np.std))}
        out[k]["count"] = [len(x)]
    return out


def _merge_episode_stats(stats: list[dict]) -> dict:
    """Global stats from per-episode ones (count-weighted mean and variance)."""
    out = {}
    for k in stats[0]:
        n = np.array([s[k]["count"][0] for s in stats], np.float64)
        mean = np.array([s[k]["mean"] for s in stats], np.float64)
        std = np.array([s[k]["std"] for s in stats], np.float64)
        w = (n / n.sum()).reshape((-1,) + (1,) * (mean.ndim - 1))
        m = (w * mean).sum(0)
        var = (w * (std**2 + (mean - m) ** 2)).sum(0)
        out[k] = {"min": np.min([s[k]["min"] for s in stats], 0).tolist(),
                  "max": np.max([s[k]["max"] for s in stats], 0).tolist(),
                  "mean": m.tolist(), "std": np.sqrt(var).tolist(), "count": [int(n.sum())]}
    return out
