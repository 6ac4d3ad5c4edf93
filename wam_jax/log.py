"""Progress bars and metric writing (stdout + TensorBoard event files + JSONL).

Training and evaluation loops use :class:`MetricWriter` and :func:`progress`; nothing else in the
library prints metrics directly. TensorBoard files go to ``<logdir>/tb``; every scalar record also goes
to ``<logdir>/metrics.jsonl`` so results are greppable without TensorBoard.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Iterable, Mapping
from typing import Any

from tqdm.auto import tqdm


def progress(iterable: Iterable | None = None, *, total: int | None = None, desc: str = "", **kw) -> tqdm:
    """A tqdm progress bar on stderr (plain text when not a TTY, so CI logs stay readable)."""
    return tqdm(iterable, total=total, desc=desc, dynamic_ncols=True, file=sys.stderr,
                mininterval=1.0, **kw)


def _scalar(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError) as e:
        raise TypeError(f"metric value {v!r} is not a scalar") from e


class MetricWriter:
    """Writes scalar metrics to stdout, TensorBoard and JSONL.

    Args:
      logdir: directory for ``tb/`` event files and ``metrics.jsonl``; None disables file output.
      stdout: print one line per :meth:`write` call.
    """

    def __init__(self, logdir: str | None, *, stdout: bool = True, tensorboard: bool = True):
        self.logdir = logdir
        self.stdout = stdout
        self._tb = None
        self._jsonl = None
        if logdir:
            os.makedirs(logdir, exist_ok=True)
            self._jsonl = open(os.path.join(logdir, "metrics.jsonl"), "a")
            if tensorboard:
                from tensorboardX import SummaryWriter

                self._tb = SummaryWriter(os.path.join(logdir, "tb"))

    def write(self, step: int, metrics: Mapping[str, Any], *, prefix: str = "") -> dict[str, float]:
        vals = {f"{prefix}{k}": _scalar(v) for k, v in metrics.items()}
        if self.stdout:
            body = " ".join(f"{k}={_fmt(v)}" for k, v in vals.items())
            print(f"[step {step}] {body}", flush=True)
        if self._tb is not None:
            for k, v in vals.items():
                if math.isfinite(v):
                    self._tb.add_scalar(k, v, step)
        if self._jsonl is not None:
            self._jsonl.write(json.dumps({"step": int(step), "time": time.time(), **vals}) + "\n")
            self._jsonl.flush()
        return vals

    def flush(self) -> None:
        if self._tb is not None:
            self._tb.flush()
        if self._jsonl is not None:
            self._jsonl.flush()

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()
            self._tb = None
        if self._jsonl is not None:
            self._jsonl.close()
            self._jsonl = None

    def __enter__(self) -> MetricWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _fmt(v: float) -> str:
    if v == 0 or (1e-3 <= abs(v) < 1e5):
        return f"{v:.4f}"
    return f"{v:.3e}"
