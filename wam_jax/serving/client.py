"""Synchronous client for the policy server (numpy + msgpack + websockets only; no JAX).

Drop-in for openpi's ``WebsocketClientPolicy`` (same constructor, ``infer``, ``get_server_metadata``),
plus typed errors (:class:`~wam_jax.serving.protocol.ServerError`), a timeout, connection retries,
``close()`` / context manager, and :func:`health` for the HTTP health endpoint::

    from wam_jax.serving.client import WebsocketClientPolicy
    with WebsocketClientPolicy("127.0.0.1", 8000) as policy:
        out = policy.infer({"image": img_uint8, "state": raw_state_f32, "prompt": "kick the ball"})
        out["actions"]  # (H, 66) float32, un-normalised
"""

from __future__ import annotations

import http.client
import json
import time

import websockets.sync.client

from wam_jax.serving import msgpack_numpy
from wam_jax.serving.protocol import HEALTH_PATH, decode_error


class WebsocketClientPolicy:
    """One WebSocket connection to a policy server; strictly one request in flight.

    Args:
      host: host name/IP, or a full ``ws://`` URI.
      port: TCP port (omit when ``host`` is a URI that has one).
      timeout: seconds to wait for each reply (None = forever).
      connect_timeout: keep retrying a refused connection for this long (the server may still be loading).
      api_key: sent as ``Authorization: Api-Key <key>`` (openpi's convention).
    """

    def __init__(self, host: str = "127.0.0.1", port: int | None = 8000, *, timeout: float | None = None,
                 connect_timeout: float = 0.0, api_key: str | None = None):
        self._uri = host if host.startswith("ws") else f"ws://{host}"
        if port is not None and not host.startswith("ws"):
            self._uri += f":{port}"
        self._timeout = timeout
        self._packer = msgpack_numpy.Packer()
        headers = {"Authorization": f"Api-Key {api_key}"} if api_key else None
        deadline = time.monotonic() + connect_timeout
        while True:
            try:
                self._ws = websockets.sync.client.connect(
                    self._uri, compression=None, max_size=None, additional_headers=headers,
                    open_timeout=max(10.0, connect_timeout),
                ).__enter__()  # entering = "I own closing it" (silences websockets>=17's legacy warning)
                break
            except (ConnectionRefusedError, OSError):
                if time.monotonic() >= deadline:
                    raise
                time.sleep(0.2)
        self._metadata = msgpack_numpy.unpackb(self._ws.recv(timeout=max(10.0, connect_timeout)))

    def get_server_metadata(self) -> dict:
        return self._metadata

    def infer(self, obs: dict) -> dict:
        """Send one observation; return the reply dict. Error replies raise ``ServerError``."""
        self._ws.send(self._packer.pack(obs))
        reply = self._ws.recv(timeout=self._timeout)
        if isinstance(reply, str):
            raise decode_error(reply)
        return msgpack_numpy.unpackb(reply)

    def send_raw(self, frame: bytes | str) -> dict:
        """Send an arbitrary frame (for protocol tests); returns the decoded reply or raises ServerError."""
        self._ws.send(frame)
        reply = self._ws.recv(timeout=self._timeout)
        if isinstance(reply, str):
            raise decode_error(reply)
        return msgpack_numpy.unpackb(reply)

    def reset(self) -> None:
        """openpi's BasePolicy API; the server keeps no per-episode state."""

    def close(self) -> None:
        self._ws.close()

    def __enter__(self) -> WebsocketClientPolicy:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def health(host: str = "127.0.0.1", port: int = 8000, timeout: float = 5.0) -> dict:
    """GET ``/healthz``; returns the JSON body, raises on a non-200 answer or a refused connection."""
    conn = http.client.HTTPConnection(host, port, timeout=timeout)
    try:
        conn.request("GET", HEALTH_PATH)
        resp = conn.getresponse()
        body = resp.read().decode()
        if resp.status != 200:
            raise RuntimeError(f"health check of {host}:{port} answered {resp.status}: {body}")
        return json.loads(body)
    finally:
        conn.close()
