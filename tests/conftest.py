"""Test harness: CPU only, shared helpers for fake-device subprocesses."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

# Must happen before jax is imported anywhere in the test process.
os.environ["JAX_PLATFORMS"] = "cpu"
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import pytest  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parent.parent


def run_python(code: str, *, devices: int = 1, timeout: float = 900, env: dict | None = None,
               cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh Python with ``devices`` fake CPU devices; raise with its output on failure."""
    full_env = dict(os.environ)
    full_env["JAX_PLATFORMS"] = "cpu"
    full_env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    full_env["PYTHONPATH"] = str(REPO_ROOT) + os.pathsep + full_env.get("PYTHONPATH", "")
    if env:
        full_env.update(env)
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=timeout,
        env=full_env, cwd=str(cwd or REPO_ROOT),
    )
    if proc.returncode != 0:
        raise AssertionError(
            f"subprocess failed (rc={proc.returncode})\n--- stdout ---\n{proc.stdout[-8000:]}\n"
            f"--- stderr ---\n{proc.stderr[-8000:]}"
        )
    return proc


@pytest.fixture(scope="session")
def fake_devices():
    """Callable fixture: ``fake_devices(code, n=8)`` runs code in a subprocess with n CPU devices."""

    def _run(code: str, n: int = 8, **kw) -> subprocess.CompletedProcess:
        return run_python(code, devices=n, **kw)

    return _run


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def fast_cpu_compile() -> dict:
    """``jax.jit(..., compiler_options=fast_cpu_compile)``: XLA:CPU at LLVM -O0 without the fusion
    emitters (``fast_xla.FAST_CPU_COMPILE``), ~3x shorter compiles on 2 cores. For tests that compile
    many programs to compare their numbers with each other."""
    from fast_xla import FAST_CPU_COMPILE

    return dict(FAST_CPU_COMPILE)


# Tests that share session fixtures stay on one pytest-xdist worker: every file is one group, and so is
# each of these folders (tests/serving: the trained and random-param checkpoints, the server process;
# tests/data: the default datasets). Without a group, xdist would spread a file's tests over the workers
# and each would compile its module fixtures again.
SHARED_FOLDERS = ("data", "serving")
# The longest groups go first, so that neither worker is left running one at the end (CI, 2 cores: the
# training-system file alone takes ~6 minutes: session 21, 120 + 99 + 86 s of calls and 62 s of setup).
FIRST = ("train/test_train_system.py", "data", "envs/test_envs_warp.py", "test_benchmarks.py",
         "envs/test_envs_mjx.py", "serving")


def xdist_group_of(path: Path) -> str:
    rel = path.resolve().relative_to(REPO_ROOT / "tests")
    return rel.parts[0] if len(rel.parts) > 1 and rel.parts[0] in SHARED_FOLDERS else rel.as_posix()


def pytest_collection_modifyitems(config, items):
    group = {item: xdist_group_of(item.path) for item in items}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(group[item]))
    # stable sort: collection order within a rank
    items.sort(key=lambda item: FIRST.index(group[item]) if group[item] in FIRST else len(FIRST))
