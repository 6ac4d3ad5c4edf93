"""Session fixtures for the policy/serving tests.

* ``trained_checkpoint``: the ``tiny`` preset (32x32 frames) trained for two stage-3 steps by
  ``wam_jax.train.loop.run_stage`` on a procedural G1 LeRobot dataset written by ``wam_jax.data.synthetic``
  (orbax params + config.json + norm_stats.json + prompt table). The training run is a subprocess started
  with the session, so its compilation overlaps the other tests.
* ``tiny_checkpoint``: the same config and directory layout in seconds (random params saved through the
  training checkpoint API, real norm stats and prompt table of the same dataset), for everything that
  needs *a* checkpoint but not a trained one.
* ``served``: ``python -m wam_jax.serving --checkpoint DIR --port 0`` as a subprocess (what a user runs),
  on 127.0.0.1; yields (process, port).
* ``openpi_python``: a small virtualenv with the official ``openpi-client==0.1.2`` (it pins numpy<2, so
  it cannot share our interpreter), created once under pytest's git-ignored cache dir and reused.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from serving_constants import IMAGE_SIZE, REPO

OPENPI_CLIENT = "openpi-client==0.1.2"
# openpi-client imports typing_extensions without declaring it as a dependency
OPENPI_EXTRA = ("typing_extensions",)


def tiny_config(root: Path, steps: int = 2):
    """tiny preset, 32x32 frames, stage-3 data = a procedural G1 LeRobot dataset (DATA's default-data
    generator) written under ``root``; workdir ``root/ckpt``."""
    import dataclasses

    from wam_jax import configs
    from wam_jax.data.synthetic import write_g1_dataset

    data = write_g1_dataset(root / "g1_data", episodes=2, length=40, size=IMAGE_SIZE)
    cfg = configs.tiny()
    stage3 = dataclasses.replace(cfg.train.stage3, steps=steps, warmup_steps=1, repeated_diffusion_steps=1)
    return dataclasses.replace(
        cfg,
        model=dataclasses.replace(cfg.model, wam=dataclasses.replace(cfg.model.wam, image_size=IMAGE_SIZE)),
        data=dataclasses.replace(cfg.data, dataset=str(data), per_device_batch=1),
        train=dataclasses.replace(cfg.train, workdir=str(root / "ckpt"), ckpt_every=steps, stage3=stage3),
    )


def train_tiny_checkpoint(root: Path, steps: int = 2) -> Path:
    """Train ``steps`` stage-3 steps with the real training loop (``run_stage``) on the procedural data."""
    from wam_jax.train.loop import run_stage

    return Path(run_stage(tiny_config(root, steps), 3))


def init_tiny_checkpoint(root: Path, prompts=None) -> Path:
    """A checkpoint directory of the same config in seconds: random params (``wam.random_init``, no
    model compile) saved through the training checkpoint API, with the dataset's real norm stats
    (``compute_stats``) and prompt table (``collect_prompts`` + ``build_prompt_table``)."""
    import jax
    import numpy as np
    import optax

    from wam_jax.data.loader import collect_prompts
    from wam_jax.data.stats import main_compute_stats
    from wam_jax.models import text as text_mod
    from wam_jax.models.wam import MotionWAM, dummy_batch, random_init
    from wam_jax.train import checkpoint, state

    cfg = tiny_config(root)
    prompts = list(prompts) if prompts is not None else collect_prompts([cfg.data.dataset])
    table = text_mod.build_prompt_table(prompts, cfg.model.text)
    _, stats, _ = main_compute_stats(cfg.data.dataset, out=str(root / "stats.json"))
    batch = dummy_batch(cfg.model, 1, stage=2)
    params = random_init(MotionWAM(cfg.model), jax.random.PRNGKey(0), batch, np.asarray(table.table[:1]))
    st = state.create(params, optax.identity(), jax.random.PRNGKey(1))
    ck = checkpoint.Checkpointer(cfg.train.workdir, keep=1, async_save=False)
    ck.save(0, st)
    ck.close()
    checkpoint.save_assets(cfg.train.workdir, cfg, norm_stats={"g1_sim": stats}, prompt_table=table)
    return Path(cfg.train.workdir)


class TrainingProcess:
    """``train_tiny_checkpoint`` in a subprocess, started with the session so the training loop's
    compilation overlaps the other tests (two cores); :meth:`result` waits for the checkpoint dir."""

    def __init__(self, root: Path):
        code = ("import sys; sys.path.insert(0, sys.argv[1]); from pathlib import Path; import conftest; "
                "print('CHECKPOINT', conftest.train_tiny_checkpoint(Path(sys.argv[2])), flush=True)")
        env = dict(os.environ, JAX_PLATFORMS="cpu",
                   PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen([sys.executable, "-c", code, str(Path(__file__).parent), str(root)],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                                     cwd=str(REPO))

    def result(self, timeout: float = 900) -> Path:
        out, _ = self.proc.communicate(timeout=timeout)
        m = re.search(r"^CHECKPOINT (.+)$", out, re.M)
        if self.proc.returncode != 0 or not m:
            raise AssertionError(f"tiny training run failed (rc={self.proc.returncode}):\n{out[-6000:]}")
        return Path(m.group(1))


@pytest.fixture(scope="session")
def training_process(tmp_path_factory):
    """Starts the tiny training run (see TrainingProcess); requested by ``tiny_checkpoint`` too, so it
    starts with the first checkpoint-using test."""
    tp = TrainingProcess(tmp_path_factory.mktemp("trained_policy"))
    yield tp
    if tp.proc.poll() is None:
        tp.proc.kill()
        tp.proc.wait()


@pytest.fixture(scope="session")
def trained_checkpoint(training_process) -> Path:
    """The tiny config trained for two stage-3 steps by ``run_stage`` on the procedural G1 data."""
    return training_process.result()


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory, training_process) -> Path:
    """A same-config checkpoint written in seconds (random params; see init_tiny_checkpoint)."""
    # Developer speed-up, opt-in only (CI never sets it): reuse an existing checkpoint directory.
    reuse = os.environ.get("WAM_POLICY_TEST_CHECKPOINT")
    if reuse:
        return Path(reuse)
    return init_tiny_checkpoint(tmp_path_factory.mktemp("tiny_policy"))


class ServerProcess:
    """``python -m wam_jax.serving`` in a subprocess; started early, waited for lazily (it compiles its
    batch sizes while the in-process tests compile theirs: two cores, two compilers)."""

    def __init__(self, checkpoint: Path):
        env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1",
                   PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "wam_jax.serving", "--checkpoint", str(checkpoint), "--host", "127.0.0.1",
             "--port", "0", "--max-batch", "2"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=str(REPO),
        )
        self.lines: list[str] = []
        self.port: int | None = None
        self._ready = threading.Event()
        threading.Thread(target=self._drain, daemon=True).start()  # never block on a full pipe

    def _drain(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)
            m = re.search(r"listening on ws://127\.0\.0\.1:(\d+)", line)
            if m and self.port is None:
                self.port = int(m.group(1))
                self._ready.set()
        self._ready.set()  # process ended

    def wait_ready(self, timeout: float = 300) -> int:
        self._ready.wait(timeout)
        if self.port is None:
            self.stop()
            raise AssertionError("policy server did not start:\n" + "".join(self.lines[-60:]))
        return self.port

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()


@pytest.fixture(scope="session")
def server_process(tiny_checkpoint):
    sp = ServerProcess(tiny_checkpoint)
    yield sp
    sp.stop()


@pytest.fixture(scope="session")
def served(server_process):
    """(process, port, output lines) of the running server."""
    port = server_process.wait_ready()
    return server_process.proc, port, server_process.lines


@pytest.fixture(scope="session")
def openpi_python(request) -> Path:
    """Python of a virtualenv holding the official openpi-client (created once, then reused)."""
    root = Path(request.config.cache.mkdir("openpi_client_venv"))
    py = root / "bin" / "python"
    check = [str(py), "-c", "import openpi_client.action_chunk_broker, numpy; assert numpy.__version__ < '2'"]
    if py.exists() and subprocess.run(check, capture_output=True).returncode == 0:
        return py
    base = getattr(sys, "_base_executable", sys.executable)
    subprocess.run([base, "-m", "venv", "--clear", str(root)], check=True, capture_output=True)
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check", OPENPI_CLIENT,
                        *OPENPI_EXTRA],
                       capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise AssertionError(f"could not install {OPENPI_CLIENT} into {root} (PyPI must be reachable):\n"
                             f"{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    subprocess.run(check, check=True)
    return py
