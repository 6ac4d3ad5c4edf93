"""Asyncio WebSocket policy server (openpi protocol; see :mod:`wam_jax.serving.protocol`).

Design:
  * one coroutine per connection decodes and validates requests (cheap numpy checks, on the event
    loop) and answers malformed ones at once with an error reply; valid ones go into ONE queue;
  * ONE batch worker takes every request that is waiting (up to ``max_batch``, optionally waiting
    ``batch_wait_ms`` for more), and runs them as one device batch in ONE dedicated thread. So requests
    from several clients are batched, never interleaved on the device, and the event loop stays free
    (health checks, handshakes and error replies are answered while the device is busy);
  * ``infer_ms`` is measured around the policy call, which returns host numpy arrays, i.e. after the
    device result is ready (no timer that stops at dispatch);
  * ``GET /healthz`` on the same port answers HTTP 200 with a JSON body (served requests, queue depth).

The policy object is duck-typed (:class:`wam_jax.policy.Policy` implements it):
  ``metadata -> dict``, ``prepare(obs: dict) -> Any`` (raises ``RequestError``; runs on the event loop, so
  no device work), ``run_batch(list_of_prepared) -> list[dict]`` (blocks until results are on the host).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import http
import json
import logging
import threading
import time
import traceback
from typing import Any

import websockets
from websockets.asyncio.server import ServerConnection, serve
from websockets.http11 import Request

from wam_jax.serving import msgpack_numpy
from wam_jax.serving.protocol import (
    BAD_MESSAGE,
    BAD_REQUEST,
    HEALTH_PATH,
    INTERNAL,
    PROTOCOL_NAME,
    TOO_LARGE,
    RequestError,
    encode_error,
)

log = logging.getLogger("wam_jax.serving")


@dataclasses.dataclass
class _Pending:
    prepared: Any
    future: asyncio.Future
    t_enqueued: float


class PolicyServer:
    """Serve ``policy`` over WebSocket on ``host:port`` (port 0 = pick a free one).

    Args:
      policy: object with ``metadata``, ``prepare(obs)`` and ``run_batch(prepared_list)``.
      max_batch: most requests run in one device batch.
      batch_wait_ms: after the first request of a batch, wait this long for more (0 = take what waits).
      max_request_bytes: soft limit; a larger frame gets a TOO_LARGE error reply, the connection stays.
      hard_max_bytes: WebSocket ``max_size``; a larger frame is refused by the WebSocket layer (close 1009)
        before it is buffered. Default 4 x the soft limit.
      metadata: extra entries merged into the handshake metadata.
    """

    def __init__(self, policy: Any, host: str = "127.0.0.1", port: int = 8000, *, max_batch: int = 8,
                 batch_wait_ms: float = 0.0, max_request_bytes: int = 16 << 20,
                 hard_max_bytes: int | None = None, metadata: dict | None = None):
        if max_batch < 1:
            raise ValueError(f"max_batch must be >= 1, got {max_batch}")
        self.policy = policy
        self.host = host
        self.port = port
        self.max_batch = max_batch
        self.batch_wait_ms = batch_wait_ms
        self.max_request_bytes = max_request_bytes
        self.hard_max_bytes = hard_max_bytes or 4 * max_request_bytes
        self._metadata = {
            **dict(policy.metadata),
            "protocol": PROTOCOL_NAME,
            "max_batch": max_batch,
            "max_request_bytes": max_request_bytes,
            **(metadata or {}),
        }
        self._metadata_frame = msgpack_numpy.packb(self._metadata)
        self._device = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="policy-device")
        self.stats = {"requests": 0, "errors": 0, "batches": 0, "connections": 0, "max_batch_seen": 0}
        self._queue: asyncio.Queue[_Pending] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._thread_error: BaseException | None = None

    @property
    def metadata(self) -> dict:
        return dict(self._metadata)

    # ------------------------------------------------------------------------------------- serving
    async def serve(self, ready: threading.Event | None = None) -> None:
        """Run until :meth:`stop` (or cancellation)."""
        self._loop = asyncio.get_running_loop()
        self._queue = asyncio.Queue()
        self._stop = asyncio.Event()
        worker = asyncio.create_task(self._batch_worker())
        async with serve(self._handle, self.host, self.port, compression=None, max_size=self.hard_max_bytes,
                         process_request=self._process_request) as server:
            sock = next(iter(server.sockets))
            self.port = sock.getsockname()[1]
            log.info("policy server listening on ws://%s:%d", self.host, self.port)
            if ready is not None:
                ready.set()
            try:
                await self._stop.wait()
            finally:
                worker.cancel()
                # Finish every batch that has begun before closing sockets.
                self._device.shutdown(wait=True)

    def serve_forever(self) -> None:
        """Blocking entry point (``python -m wam_jax.serving``)."""
        asyncio.run(self.serve())

    def start_in_thread(self, timeout: float = 60.0) -> PolicyServer:
        """Start serving in a daemon thread (tests, notebooks); returns once the socket is bound."""

        def _run():
            try:
                asyncio.run(self.serve(self._ready))
            except BaseException as e:  # surfaced by start_in_thread
                self._thread_error = e
                self._ready.set()

        self._thread = threading.Thread(target=_run, name="policy-server", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise TimeoutError(f"policy server did not start within {timeout} s")
        if self._thread_error is not None:
            raise RuntimeError(f"policy server failed to start: {self._thread_error!r}") from self._thread_error
        return self

    def stop(self, timeout: float = 30.0) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(timeout)

    def __enter__(self) -> PolicyServer:
        return self.start_in_thread()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ----------------------------------------------------------------------------------- handlers
    def _process_request(self, connection: ServerConnection, request: Request):
        if request.path == HEALTH_PATH:
            body = {"status": "ok", "queue": self._queue.qsize() if self._queue else 0, **self.stats}
            return connection.respond(http.HTTPStatus.OK, json.dumps(body) + "\n")
        return None  # proceed with the WebSocket handshake

    async def _handle(self, ws: ServerConnection) -> None:
        self.stats["connections"] += 1
        peer = ws.remote_address
        try:
            await ws.send(self._metadata_frame)
            prev_total_ms: float | None = None
            async for message in ws:
                t0 = time.perf_counter()
                try:
                    reply = await self._serve_one(message)
                    reply["server_timing"]["prev_total_ms"] = prev_total_ms
                    await ws.send(msgpack_numpy.packb(reply))
                except RequestError as e:
                    self.stats["errors"] += 1
                    log.info("request error from %s: [%s] %s", peer, e.kind, e.message)
                    await ws.send(encode_error(e.kind, e.message))
                except websockets.ConnectionClosed:
                    raise
                except Exception as e:  # a server-side bug: reply, log, keep the connection
                    self.stats["errors"] += 1
                    log.error("internal error serving %s:\n%s", peer, traceback.format_exc())
                    await ws.send(encode_error(INTERNAL, f"{type(e).__name__}: {e}"))
                prev_total_ms = (time.perf_counter() - t0) * 1e3
        except websockets.ConnectionClosed:
            pass

    async def _serve_one(self, message: bytes | str) -> dict:
        if isinstance(message, str):
            raise RequestError(BAD_MESSAGE, "expected a binary msgpack-numpy frame, got a text frame")
        if len(message) > self.max_request_bytes:
            raise RequestError(
                TOO_LARGE, f"request of {len(message)} bytes exceeds the server limit of "
                f"{self.max_request_bytes} bytes (--max-request-bytes)"
            )
        try:
            obs = msgpack_numpy.unpackb(message)
        except msgpack_numpy.DecodeError as e:
            raise RequestError(BAD_MESSAGE, str(e)) from None
        if not isinstance(obs, dict):
            raise RequestError(BAD_REQUEST, f"request must be a msgpack map (observation dict), got {type(obs).__name__}")
        prepared = self.policy.prepare(obs)
        fut = self._loop.create_future()
        await self._queue.put(_Pending(prepared, fut, time.perf_counter()))
        result, timing = await fut
        return {**result, "server_timing": timing}

    async def _batch_worker(self) -> None:
        assert self._queue is not None
        loop = asyncio.get_running_loop()
        while True:
            batch = [await self._queue.get()]
            if self.batch_wait_ms > 0:
                deadline = loop.time() + self.batch_wait_ms / 1e3
                while len(batch) < self.max_batch and (left := deadline - loop.time()) > 0:
                    try:
                        batch.append(await asyncio.wait_for(self._queue.get(), left))
                    except TimeoutError:
                        break
            while len(batch) < self.max_batch and not self._queue.empty():
                batch.append(self._queue.get_nowait())
            batch = [p for p in batch if not p.future.done()]  # client went away while queued
            if not batch:
                continue
            t_start = time.perf_counter()
            try:
                results = await loop.run_in_executor(self._device, self.policy.run_batch,
                                                     [p.prepared for p in batch])
                if len(results) != len(batch):
                    raise RuntimeError(f"policy.run_batch returned {len(results)} results for {len(batch)}")
            except Exception as e:
                log.error("batch of %d failed:\n%s", len(batch), traceback.format_exc())
                err = RequestError(INTERNAL, f"inference failed: {type(e).__name__}: {e}")
                for p in batch:
                    if not p.future.done():
                        p.future.set_exception(err)
                continue
            infer_ms = (time.perf_counter() - t_start) * 1e3
            self.stats["batches"] += 1
            self.stats["requests"] += len(batch)
            self.stats["max_batch_seen"] = max(self.stats["max_batch_seen"], len(batch))
            for p, r in zip(batch, results, strict=True):
                if not p.future.done():
                    timing = {"infer_ms": infer_ms, "queue_ms": (t_start - p.t_enqueued) * 1e3,
                              "batch_size": len(batch)}
                    p.future.set_result((r, timing))


__all__ = ["PolicyServer", "RequestError", "BAD_REQUEST", "TOO_LARGE"]
