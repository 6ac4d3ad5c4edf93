"""openpi-compatible WebSocket policy serving.

* :mod:`wam_jax.serving.server`  -- asyncio server (``python -m wam_jax.serving --checkpoint DIR``)
* :mod:`wam_jax.serving.client`  -- synchronous client (numpy/msgpack/websockets only; robot side)
* :mod:`wam_jax.serving.protocol` -- message schema and error replies
* :mod:`wam_jax.serving.msgpack_numpy` -- openpi's msgpack encoding of numpy arrays
* :mod:`wam_jax.serving.chunking` -- execute k of H chunk steps, temporal ensembling

Importing this package imports nothing heavy (no JAX, mujoco, torch or grain): submodules are imported
explicitly by their users.
"""
