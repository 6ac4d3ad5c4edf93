"""MP4 encode/decode with PyAV: frame-accurate random access by frame index.

LeRobot stores one mp4 per (episode, camera) in v2.x, and several episodes concatenated in one mp4 in
v3.0 (each episode starting at ``from_timestamp``). Frames are addressed by index ``i`` at time
``from_ts + i / fps``; decoded frames are mapped back to indices by rounding their presentation time,
so B-frames, odd time bases and GOP sizes do not shift the window.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from fractions import Fraction
from pathlib import Path

import av
import numpy as np


class VideoError(ValueError):
    """A video file is missing, unreadable, truncated or inconsistent with its metadata."""


def encode_video(path: str | Path, frames: np.ndarray, fps: float, *, codec: str = "libx264",
                 crf: int = 18, gop: int = 10, lossless: bool = False) -> None:
    """Write ``frames`` uint8 (T, H, W, 3) RGB to an mp4.

    ``lossless=True`` uses libx264rgb at crf 0 (bit-exact RGB read-back, used by round-trip tests);
    otherwise yuv420p at ``crf``. No B-frames and a short GOP keep random access cheap.
    """
    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise VideoError(f"{path}: frames must be uint8 (T, H, W, 3), got {frames.dtype} {frames.shape}")
    t, h, w, _ = frames.shape
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rate = Fraction(fps).limit_denominator(1001)
    with av.open(str(path), mode="w") as container:
        if lossless:
            stream = container.add_stream("libx264rgb", rate=rate)
            stream.pix_fmt = "rgb24"
            stream.options = {"crf": "0", "preset": "ultrafast",
                              "x264-params": f"keyint={gop}:min-keyint={gop}:bframes=0:scenecut=0"}
        else:
            if h % 2 or w % 2:
                raise VideoError(f"{path}: yuv420p needs even height/width, got {h}x{w}")
            stream = container.add_stream(codec, rate=rate)
            stream.pix_fmt = "yuv420p"
            if codec == "libx264":
                stream.options = {"crf": str(crf), "preset": "veryfast",
                                  "x264-params": f"keyint={gop}:min-keyint={gop}:bframes=0:scenecut=0"}
            else:
                stream.options = {"g": str(gop)}
        stream.width, stream.height = w, h
        for i in range(t):
            frame = av.VideoFrame.from_ndarray(frames[i], format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def probe_video(path: str | Path) -> dict:
    """Header facts: number of frames (0 if the container does not say), fps, height, width, duration_s."""
    path = Path(path)
    if not path.is_file():
        raise VideoError(f"video file {path} does not exist")
    try:
        with av.open(str(path)) as c:
            if not c.streams.video:
                raise VideoError(f"video file {path} has no video stream")
            s = c.streams.video[0]
            dur = float(s.duration * s.time_base) if s.duration else (
                c.duration / 1e6 if c.duration else 0.0)
            return {"frames": int(s.frames or 0), "fps": float(s.average_rate or 0), "height": s.height,
                    "width": s.width, "duration_s": dur}
    except av.error.FFmpegError as e:
        raise VideoError(f"video file {path} cannot be opened ({e}); the file is corrupt or truncated: "
                         "re-encode or re-download it") from e


class VideoReader:
    """Random access to frames of mp4 files, keeping a few containers open per thread.

    Containers are never shared between threads or processes (dropped on pickling, re-opened lazily).
    """

    def __init__(self, max_open: int = 8, decoder_threads: int = 1):
        self.max_open = max_open
        self.decoder_threads = decoder_threads
        self._local = threading.local()  # containers are not thread-safe: one set per thread

    def __getstate__(self):
        return {"max_open": self.max_open, "decoder_threads": self.decoder_threads}

    def __setstate__(self, state):
        self.__init__(state["max_open"], state.get("decoder_threads", 1))

    @property
    def _open(self) -> OrderedDict:
        d = getattr(self._local, "open", None)
        if d is None:
            d = self._local.open = OrderedDict()
        return d

    def close(self) -> None:
        """Close this thread's open containers."""
        for c in self._open.values():
            c.close()
        self._open.clear()

    def _container(self, path: str):
        c = self._open.pop(path, None)
        if c is None:
            if not Path(path).is_file():
                raise VideoError(f"video file {path} does not exist")
            try:
                c = av.open(path)
            except av.error.FFmpegError as e:
                raise VideoError(f"video file {path} cannot be opened ({e}); the file is corrupt or "
                                 "truncated: re-encode or re-download it") from e
            if not c.streams.video:
                c.close()
                raise VideoError(f"video file {path} has no video stream")
            # one decoder thread: parallelism comes from the loader's threads/processes, and codec
            # thread pools per container oversubscribe the cores (measured: not slower even alone)
            c.streams.video[0].codec_context.thread_count = self.decoder_threads
        self._open[path] = c
        while len(self._open) > self.max_open:
            _, old = self._open.popitem(last=False)
            old.close()
        return c

    def read(self, path: str | Path, indices, fps: float, *, from_ts: float = 0.0,
             size: int | None = None) -> np.ndarray:
        """Frames ``indices`` (any order, repeats allowed) -> uint8 (len(indices), H, W, 3) RGB.

        ``size`` resizes to (size, size) during colour conversion (swscale, area filter) after a
        centre crop to square. Raises :class:`VideoError` naming the file when a frame is missing
        (truncated file) or the stream cannot be decoded.
        """
        path = str(path)
        indices = np.asarray(indices, dtype=np.int64)
        wanted = sorted(set(indices.tolist()))
        try:
            got = self._decode(path, wanted, fps, from_ts, size)
        except av.error.FFmpegError as e:
            self._drop(path)
            raise VideoError(f"video file {path}: decoding failed near frame {wanted[0]} ({e}); the file "
                             "is corrupt: re-encode it") from e
        missing = [i for i in wanted if i not in got]
        if missing:
            self._drop(path)
            raise VideoError(
                f"video file {path}: frames {missing[:5]}{'...' if len(missing) > 5 else ''} (from_ts="
                f"{from_ts:.4f}s, fps={fps}) are not in the stream; the file is truncated or shorter than "
                "the episode length in the metadata: re-encode the episode or fix meta/episodes")
        return np.stack([got[i] for i in indices.tolist()])

    def _drop(self, path: str) -> None:
        c = self._open.pop(path, None)
        if c is not None:
            c.close()

    def _decode(self, path, wanted, fps, from_ts, size) -> dict[int, np.ndarray]:
        c = self._container(path)
        s = c.streams.video[0]
        tb = float(s.time_base)
        start_time = float(s.start_time * s.time_base) if s.start_time is not None else 0.0
        first_t = from_ts + wanted[0] / fps
        c.seek(int(round((first_t + start_time) / tb)), stream=s, backward=True, any_frame=False)
        want = set(wanted)
        out: dict[int, np.ndarray] = {}
        last = wanted[-1]
        for frame in c.decode(s):
            if frame.pts is None:
                continue
            t = frame.pts * tb - start_time
            idx = int(round((t - from_ts) * fps))
            if idx in want and idx not in out:
                out[idx] = _to_rgb(frame, size)
                if len(out) == len(want):
                    break
            if idx > last:
                break
        return out


def _to_rgb(frame, size: int | None) -> np.ndarray:
    if size is None:
        return frame.to_ndarray(format="rgb24")
    h, w = frame.height, frame.width
    if h != w:  # centre crop to square first (keeps the aspect ratio of the scene)
        arr = frame.to_ndarray(format="rgb24")
        m = min(h, w)
        y0, x0 = (h - m) // 2, (w - m) // 2
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(arr[y0:y0 + m, x0:x0 + m]), format="rgb24")
    if frame.height == size and frame.width == size:
        return frame.to_ndarray(format="rgb24")
    return frame.reformat(width=size, height=size, format="rgb24", interpolation="AREA").to_ndarray()
