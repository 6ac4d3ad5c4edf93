"""Server mechanics with a recording numpy policy: batching without interleaving, per-client answers,
error replies (every kind) while another client keeps being served, size limits, health endpoint.

The policy here is deliberately tiny and slow (sleeps) so that concurrency is observable; the real
MotionWAM policy behind the same server is tested in test_serving_openpi.py.
"""

from __future__ import annotations

import threading
import time

import msgpack
import numpy as np
import pytest
import websockets

from wam_jax.serving import msgpack_numpy
from wam_jax.serving.client import WebsocketClientPolicy, health
from wam_jax.serving.protocol import (
    BAD_MESSAGE,
    BAD_REQUEST,
    TOO_LARGE,
    UNKNOWN_PROMPT,
    RequestError,
    ServerError,
    check_array,
    check_prompt,
)
from wam_jax.serving.server import PolicyServer

PROMPTS = ("walk forward", "kick the ball")


class RecordingPolicy:
    """actions = state[None, :] * (prompt index + 1) + arange(H)[:, None]; detects overlapping batches."""

    metadata = {"name": "recording", "prompts": list(PROMPTS)}

    def __init__(self, delay: float = 0.02, horizon: int = 3):
        self.delay = delay
        self.horizon = horizon
        self.lock = threading.Lock()
        self.active = 0
        self.overlaps = 0
        self.batch_sizes: list[int] = []

    def prepare(self, obs):
        state = check_array(obs, "state", (4,), "f", what="raw state")
        prompt = check_prompt(obs)
        if prompt not in PROMPTS:
            raise RequestError(UNKNOWN_PROMPT, f"unknown prompt {prompt!r}")
        return state.astype(np.float32), PROMPTS.index(prompt)

    def run_batch(self, items):
        with self.lock:
            self.active += 1
            if self.active > 1:
                self.overlaps += 1
        try:
            time.sleep(self.delay)
            self.batch_sizes.append(len(items))
            return [{"actions": expected(s, p, self.horizon)} for s, p in items]
        finally:
            with self.lock:
                self.active -= 1


def expected(state, prompt_idx, horizon=3):
    return (state[None, :] * (prompt_idx + 1) + np.arange(horizon, dtype=np.float32)[:, None]).astype(np.float32)


@pytest.fixture()
def server():
    policy = RecordingPolicy()
    srv = PolicyServer(policy, "127.0.0.1", 0, max_batch=8, max_request_bytes=64 << 10,
                       hard_max_bytes=256 << 10)
    srv.start_in_thread()
    yield srv, policy
    srv.stop()


def test_msgpack_numpy_roundtrip_and_validation():
    obs = {"image": np.arange(24, dtype=np.uint8).reshape(2, 4, 3), "state": np.float32(1.5),
           "x": np.ones((0, 3), np.float64), "prompt": "hi", "nested": {"a": np.int64(3)}}
    back = msgpack_numpy.unpackb(msgpack_numpy.packb(obs))
    np.testing.assert_array_equal(back["image"], obs["image"])
    assert back["image"].dtype == np.uint8 and back["x"].shape == (0, 3)
    assert back["state"] == np.float32(1.5) and isinstance(back["state"], np.float32)
    assert back["prompt"] == "hi" and back["nested"]["a"] == 3
    # openpi's wire format: a map with byte keys
    raw = msgpack.unpackb(msgpack_numpy.packb(np.zeros((2,), np.float32)))
    assert raw[b"__ndarray__"] is True and raw[b"dtype"] == "<f4" and raw[b"shape"] == [2]
    with pytest.raises(ValueError):
        msgpack_numpy.packb(np.array([object()]))
    bad_len = msgpack.packb({b"__ndarray__": True, b"data": b"\0" * 7, b"dtype": "<f4", b"shape": [2]})
    bad_dtype = msgpack.packb({b"__ndarray__": True, b"data": b"\0" * 8, b"dtype": "|O", b"shape": [1]})
    for frame in (bad_len, bad_dtype, b"\xc1\xc1"):
        with pytest.raises(msgpack_numpy.DecodeError):
            msgpack_numpy.unpackb(frame)


def test_concurrent_clients_are_batched_not_interleaved(server):
    srv, policy = server
    n_clients, n_req = 4, 12
    errors: list[BaseException] = []

    def run(cid):
        try:
            with WebsocketClientPolicy("127.0.0.1", srv.port, timeout=30) as c:
                for i in range(n_req):
                    state = np.array([cid, i, cid * i, 1.0], np.float32)
                    prompt = PROMPTS[(cid + i) % 2]
                    out = c.infer({"state": state, "prompt": prompt})
                    np.testing.assert_array_equal(out["actions"], expected(state, (cid + i) % 2))
                    t = out["server_timing"]
                    assert t["infer_ms"] >= policy.delay * 1e3 * 0.9  # timer covers the whole device call
                    assert 1 <= t["batch_size"] <= 8
        except BaseException as e:
            errors.append(e)

    threads = [threading.Thread(target=run, args=(c,)) for c in range(n_clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors, errors
    assert policy.overlaps == 0
    assert sum(policy.batch_sizes) == n_clients * n_req
    assert max(policy.batch_sizes) > 1, "requests waiting together should share a device batch"
    h = health("127.0.0.1", srv.port)
    assert h["status"] == "ok" and h["requests"] == n_clients * n_req


def test_error_replies_while_another_client_is_served(server):
    srv, policy = server
    stop = threading.Event()
    good = {"n": 0, "err": None}

    def well_formed():
        try:
            with WebsocketClientPolicy("127.0.0.1", srv.port, timeout=30) as c:
                while not stop.is_set():
                    state = np.array([good["n"], 2, 3, 4], np.float32)
                    out = c.infer({"state": state, "prompt": PROMPTS[1]})
                    np.testing.assert_array_equal(out["actions"], expected(state, 1))
                    good["n"] += 1
        except BaseException as e:
            good["err"] = e

    t = threading.Thread(target=well_formed)
    t.start()
    ok_state = np.ones(4, np.float32)
    cases = [
        (b"\xc1 not msgpack", BAD_MESSAGE),
        ("a text frame", BAD_MESSAGE),
        (msgpack_numpy.packb([1, 2, 3]), BAD_REQUEST),
        (msgpack_numpy.packb({"prompt": PROMPTS[0]}), BAD_REQUEST),  # missing state
        (msgpack_numpy.packb({"state": np.ones(5, np.float32), "prompt": PROMPTS[0]}), BAD_REQUEST),
        (msgpack_numpy.packb({"state": np.ones(4, np.int32), "prompt": PROMPTS[0]}), BAD_REQUEST),
        (msgpack_numpy.packb({"state": ok_state, "prompt": 7}), BAD_REQUEST),
        (msgpack_numpy.packb({"state": ok_state, "prompt": "dance"}), UNKNOWN_PROMPT),
        (msgpack.packb({"state": {b"__ndarray__": True, b"data": b"12", b"dtype": "<f4", b"shape": [4]},
                        "prompt": PROMPTS[0]}), BAD_MESSAGE),
        (msgpack_numpy.packb({"state": ok_state, "prompt": PROMPTS[0], "pad": np.zeros(100_000, np.uint8)}),
         TOO_LARGE),
    ]
    with WebsocketClientPolicy("127.0.0.1", srv.port, timeout=30) as bad:
        for frame, kind in cases:
            with pytest.raises(ServerError) as ei:
                bad.send_raw(frame)
            assert ei.value.kind == kind, (frame[:40], ei.value)
        # the same connection still serves a valid request
        out = bad.infer({"state": ok_state, "prompt": PROMPTS[0]})
        np.testing.assert_array_equal(out["actions"], expected(ok_state, 0))
    # over the hard limit: refused by the WebSocket layer (1009) before buffering; others unaffected
    with WebsocketClientPolicy("127.0.0.1", srv.port, timeout=30) as huge:
        with pytest.raises(websockets.ConnectionClosed) as ei:
            huge.send_raw(msgpack_numpy.packb({"pad": np.zeros(300 << 10, np.uint8)}))
        assert ei.value.rcvd is not None and ei.value.rcvd.code == 1009
    n_before = good["n"]
    deadline = time.monotonic() + 10
    while good["n"] < n_before + 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    stop.set()
    t.join(30)
    assert good["err"] is None, good["err"]
    assert good["n"] >= n_before + 3
    assert policy.overlaps == 0
    assert health("127.0.0.1", srv.port)["errors"] == len(cases)


def test_policy_exception_becomes_internal_error_reply():
    class Broken(RecordingPolicy):
        def run_batch(self, items):
            raise FloatingPointError("boom")

    with PolicyServer(Broken(), "127.0.0.1", 0) as srv, WebsocketClientPolicy("127.0.0.1", srv.port) as c:
        for _ in range(2):  # the connection survives
            with pytest.raises(ServerError) as ei:
                c.infer({"state": np.ones(4, np.float32), "prompt": PROMPTS[0]})
            assert ei.value.kind == "internal" and "boom" in ei.value.message
