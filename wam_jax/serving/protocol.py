"""Request/response protocol of the policy server (openpi-compatible) and its error replies.

Session (the same as openpi's ``WebsocketPolicyServer``):
  1. client connects (``ws://host:port``); the server sends ONE binary frame: msgpack of the metadata
     dict (:func:`metadata_keys` lists what is in it);
  2. the client sends a binary frame: msgpack-numpy of one observation dict; the server answers with one
     binary frame: msgpack-numpy of ``{"actions": (H, 66) float32, "motion_tokens": (H, 2, 32),
     "grippers": (H, 2), "policy_timing": {...}, "server_timing": {"infer_ms", "queue_ms",
     "batch_size", "prev_total_ms"}}``; repeat.

Errors: a request the server cannot serve (not msgpack, not a dict, missing key, wrong shape or dtype,
unknown prompt, payload over the soft size limit) is answered with a TEXT frame holding JSON
``{"error": {"kind": KIND, "message": "..."}}`` and the connection stays open. openpi's client raises
``RuntimeError`` on any text frame (its convention for server errors), our :mod:`client` raises
:class:`ServerError` with the kind. A frame over the hard size limit is refused by the WebSocket layer
itself (close code 1009, "message too big") before it is buffered.
"""

from __future__ import annotations

import json

import numpy as np

# error kinds
BAD_MESSAGE = "bad_message"  # not a binary msgpack-numpy frame
BAD_REQUEST = "bad_request"  # decodes, but keys/shapes/dtypes are wrong
UNKNOWN_PROMPT = "unknown_prompt"
TOO_LARGE = "too_large"
INTERNAL = "internal"
ERROR_KINDS = (BAD_MESSAGE, BAD_REQUEST, UNKNOWN_PROMPT, TOO_LARGE, INTERNAL)

PROTOCOL_NAME = "openpi-msgpack-numpy/1"
HEALTH_PATH = "/healthz"


class RequestError(ValueError):
    """A client error that is answered with an error reply (the server keeps serving)."""

    def __init__(self, kind: str, message: str):
        if kind not in ERROR_KINDS:
            raise ValueError(f"unknown error kind {kind!r}")
        super().__init__(message)
        self.kind = kind
        self.message = message


class ServerError(RuntimeError):
    """Raised by :class:`wam_jax.serving.client.WebsocketClientPolicy` for an error reply."""

    def __init__(self, kind: str, message: str):
        super().__init__(f"policy server error [{kind}]: {message}")
        self.kind = kind
        self.message = message


def encode_error(kind: str, message: str) -> str:
    """The text frame sent for an error reply."""
    return json.dumps({"error": {"kind": kind, "message": message}})


def decode_error(text: str) -> ServerError:
    """Text frame -> :class:`ServerError` (a non-JSON text frame, e.g. an openpi traceback, is INTERNAL)."""
    try:
        err = json.loads(text)["error"]
        return ServerError(str(err["kind"]), str(err["message"]))
    except (ValueError, KeyError, TypeError):
        return ServerError(INTERNAL, text)


def check_array(obs: dict, key: str, shape: tuple[int | None, ...], kinds: str, *, what: str = "") -> np.ndarray:
    """Fetch ``obs[key]`` as a numpy array and check its shape (None = any size) and dtype kind.

    ``kinds``: allowed numpy dtype kinds, e.g. ``"u"`` for uint8 images, ``"f"`` for float, ``"iu"``.
    Raises :class:`RequestError` (BAD_REQUEST) naming the key, what was sent and what is expected.
    """
    if key not in obs:
        raise RequestError(BAD_REQUEST, f"observation is missing key {key!r}" + (f" ({what})" if what else "")
                           + f"; keys sent: {sorted(map(str, obs))}")
    value = obs[key]
    if not isinstance(value, np.ndarray | np.generic | int | float | list):
        raise RequestError(BAD_REQUEST, f"observation[{key!r}] must be a numpy array, got {type(value).__name__}")
    arr = np.asarray(value)
    if arr.dtype.kind not in kinds:
        raise RequestError(
            BAD_REQUEST, f"observation[{key!r}] has dtype {arr.dtype}; expected dtype kind {kinds!r}"
            + (f" ({what})" if what else "")
        )
    ok = arr.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, arr.shape, strict=True))
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise RequestError(BAD_REQUEST, f"observation[{key!r}] has shape {arr.shape}; expected {want}"
                           + (f" ({what})" if what else ""))
    return arr


def check_prompt(obs: dict, key: str = "prompt") -> str:
    if key not in obs:
        raise RequestError(BAD_REQUEST, f"observation is missing key {key!r} (the task instruction string)")
    p = obs[key]
    if isinstance(p, bytes):
        p = p.decode("utf-8", "replace")
    if not isinstance(p, str):
        raise RequestError(BAD_REQUEST, f"observation[{key!r}] must be a string, got {type(p).__name__}")
    return p
