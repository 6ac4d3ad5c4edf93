"""The real server (``python -m wam_jax.serving --checkpoint DIR``, a subprocess on 127.0.0.1) against the
official openpi-client (own numpy<2 virtualenv, subprocess), plus a soak test: several well-formed
clients and one malformed-request client for a few hundred requests; every well-formed request is
answered and the server's RSS grows < 5 % after warm-up."""

from __future__ import annotations

import json
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import psutil

from wam_jax.serving import msgpack_numpy
from wam_jax.serving.client import WebsocketClientPolicy, health
from wam_jax.serving.protocol import ServerError

SCRIPT = Path(__file__).with_name("openpi_client_script.py")


def test_official_openpi_client_gets_actions(served, openpi_python):
    proc, port, _ = served
    r = subprocess.run([str(openpi_python), str(SCRIPT), "127.0.0.1", str(port), "20"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert {"action_horizon", "image_shape", "prompts", "raw_state_dim", "protocol"} <= set(res["metadata_keys"])
    assert res["actions_shape"] == [16, 66] and res["actions_dtype"] == "float32" and res["finite"]
    assert res["motion_tokens_shape"] == [16, 2, 32] and res["grippers_shape"] == [16, 2]
    assert res["tokens_on_grid"]
    assert {"infer_ms", "queue_ms", "batch_size", "prev_total_ms"} <= set(res["server_timing_keys"])
    assert {"infer_ms", "pack_ms", "compute_ms", "d2h_ms"} <= set(res["policy_timing_keys"])
    assert res["step_action_shapes"] == [[66]]  # openpi's ActionChunkBroker slices our chunk per step
    assert res["error"] and "unknown_prompt" in res["error"]  # openpi raises RuntimeError on our error reply
    assert res["after_error_shape"] == [16, 66]  # and the connection keeps working


def _obs(rs, md):
    return {"image": rs.integers(0, 256, tuple(md["image_shape"]), dtype=np.uint8),
            "state": rs.uniform(-0.5, 0.5, (md["raw_state_dim"],)).astype(np.float32),
            "prompt": md["prompts"][int(rs.integers(0, len(md["prompts"])))]}


def test_soak_several_clients_with_malformed_traffic(served):
    proc, port, _ = served
    server = psutil.Process(proc.pid)
    n_clients, warm_per_client, soak_per_client = 3, 20, 80
    with WebsocketClientPolicy("127.0.0.1", port, timeout=120) as c0:
        md = c0.get_server_metadata()
    barrier = threading.Barrier(n_clients + 1)
    rss: dict[str, int] = {}
    done = {"good": 0, "bad": 0}
    errors: list[BaseException] = []
    stop_bad = threading.Event()

    def good_client(cid):
        try:
            rs = np.random.default_rng(cid)
            with WebsocketClientPolicy("127.0.0.1", port, timeout=120) as c:
                for phase, n in (("warm", warm_per_client), ("soak", soak_per_client)):
                    for _ in range(n):
                        out = c.infer(_obs(rs, md))
                        assert out["actions"].shape == (16, 66) and np.isfinite(out["actions"]).all()
                        done["good"] += 1
                    if phase == "warm":
                        barrier.wait(60)  # all clients warmed up -> RSS baseline
                        barrier.wait(60)
        except BaseException as e:
            errors.append(e)
            barrier.abort()

    def bad_client():
        rs = np.random.default_rng(99)
        frames = [b"\x00\xff garbage", msgpack_numpy.packb({"image": np.zeros((3, 3), np.uint8)}),
                  msgpack_numpy.packb({**_obs(rs, md), "state": np.zeros(7, np.float32)}),
                  msgpack_numpy.packb({**_obs(rs, md), "image": np.zeros((64, 64, 3), np.float32)}),
                  msgpack_numpy.packb({**_obs(rs, md), "prompt": "no such task"})]
        try:
            with WebsocketClientPolicy("127.0.0.1", port, timeout=120) as c:
                i = 0
                while not stop_bad.is_set():
                    try:
                        c.send_raw(frames[i % len(frames)])
                        raise AssertionError("malformed request was answered with actions")
                    except ServerError:
                        done["bad"] += 1
                    i += 1
                    time.sleep(0.005)
        except BaseException as e:
            errors.append(e)

    threads = [threading.Thread(target=good_client, args=(i,)) for i in range(n_clients)]
    bad = threading.Thread(target=bad_client)
    for t in threads + [bad]:
        t.start()
    barrier.wait(300)
    time.sleep(0.2)
    rss["warm"] = server.memory_info().rss
    barrier.wait(60)
    for t in threads:
        t.join(600)
    stop_bad.set()
    bad.join(60)
    rss["end"] = server.memory_info().rss
    assert not errors, errors
    total = n_clients * (warm_per_client + soak_per_client)
    assert done["good"] == total and done["bad"] > 20
    growth = (rss["end"] - rss["warm"]) / rss["warm"]
    print(f"soak: {total} good + {done['bad']} malformed requests; server RSS {rss['warm'] / 2**20:.1f} -> "
          f"{rss['end'] / 2**20:.1f} MiB ({100 * growth:+.2f} %)")
    assert growth < 0.05, rss
    h = health("127.0.0.1", port)
    assert h["status"] == "ok" and h["max_batch_seen"] == 2  # concurrent clients were batched
