"""Does the request buffer's device address cost Policy.infer time? (GPU question behind #9.)

Session 28 (H100): ``Policy.infer``'s compute part (the jitted call on the numpy request until its
pinned-host result is ready) took 0.55-0.64 ms longer than bench_infer's chunk on device-resident inputs,
and a trivial program with the same transfers took only 0.27 ms. The held-result A/B showed that XLA
re-records a CUDA graph whose buffers moved. This times Policy's own jitted call (cosmos2b, random
params, batch 1) in interleaved rounds with the request given as:

  numpy_arg        the packed numpy buffer (Policy's "pinned_out" mode: the call copies it to a new buffer);
  device_fixed     one device buffer made once (the floor: no copy, the same address every call);
  device_put_each  ``jax.device_put`` of the numpy buffer, then the call on it;
  donated_update   a tiny donated program writes the numpy buffer into one persistent device buffer (the
                   same address every call), then the call on it;
  numpy_arg_held   as numpy_arg, with the previous result kept alive during the call;
  pinned_view      (GPU) the "pinned_host" program on ONE persistent pinned-host request buffer that the
                   host rewrites in place through a numpy view of its memory (no transfer call: the
                   program copies it to the device itself, from the same address every call);
  pinned_put_each  (GPU) the "pinned_host" program on a ``jax.device_put`` into pinned memory per call;

plus ``Policy.infer`` itself, and how many distinct addresses the results and put requests had.

    python -m experiments.device.check_request_address $OUT/request_address.json [PRESET]
"""

from __future__ import annotations

import ctypes
import json
import sys
import time

import jax
import numpy as np

from experiments.bench_policy import _obs, random_policy
from wam_jax import configs


def main(out_path: str | None = None, preset: str = "cosmos2b", iters: int = 15, rounds: int = 4) -> dict:
    cfg = configs.get_config(preset)
    t = time.perf_counter()
    policy = random_policy(cfg, max_batch=1)
    rng = np.random.default_rng(0)
    obs = _obs(policy, rng)
    policy.infer(obs)  # compiles the call
    print(f"[check_request_address] policy + first call {time.perf_counter() - t:.1f} s", flush=True)
    layout, fn, call_params, _ = policy._call_for(1)
    item = policy.prepare(obs)
    host = {"image": item.image[None], "state": item.state[None],
            "prompt_id": np.asarray([item.prompt_id], np.int32),
            "embodiment_id": np.asarray([item.embodiment_id], np.int32)}
    packed_np = layout.pack({**host, "rng": np.asarray([0, 1], np.uint32)})
    fixed = jax.device_put(packed_np)
    update = jax.jit(lambda old, new: jax.lax.dynamic_update_slice(old, new, (0,)), donate_argnums=0)
    state = {"buf": jax.device_put(packed_np), "held": None}

    def numpy_arg():
        return fn(call_params, packed_np)

    def device_fixed():
        return fn(call_params, fixed)

    def device_put_each():
        return fn(call_params, jax.device_put(packed_np))

    def donated_update():
        state["buf"] = update(state["buf"], packed_np)
        return fn(call_params, state["buf"])

    variants = {"numpy_arg": numpy_arg, "device_fixed": device_fixed, "device_put_each": device_put_each,
                "donated_update": donated_update, "numpy_arg_held": numpy_arg}  # held: by the loop
    res: dict = {}
    if jax.default_backend() == "gpu":
        from wam_jax.policy import _jitted_sample_packed, host_transfer_shardings

        groups, arrays = policy._call_params(layout)
        fn_ph = _jitted_sample_packed(policy.model_cfg, layout, "pinned_host", groups)
        pinned_sh = host_transfer_shardings("pinned_host")[0]
        pinned = jax.block_until_ready(jax.device_put(packed_np, pinned_sh))
        view = np.ctypeslib.as_array((ctypes.c_uint8 * packed_np.size).from_address(pinned.unsafe_buffer_pointer()))
        # the program must read the buffer's current bytes: request B written into the view gives B's chunk
        other = layout.pack({**host, "image": 255 - host["image"], "rng": np.asarray([0, 1], np.uint32)})
        want_a, want_b = np.array(fn(call_params, packed_np)), np.array(fn(call_params, other))
        view[:] = other
        got_b = np.array(fn_ph(arrays, pinned))
        view[:] = packed_np
        got_a = np.array(fn_ph(arrays, pinned))
        res["pinned_view_check"] = {"max_abs_diff_a": float(np.abs(got_a - want_a).max()),
                                    "max_abs_diff_b": float(np.abs(got_b - want_b).max()),
                                    "a_vs_b": float(np.abs(want_a - want_b).max())}
        print(f"[check_request_address] pinned view check {res['pinned_view_check']}", flush=True)

        def pinned_view():
            view[:] = packed_np
            return fn_ph(arrays, pinned)

        def pinned_put_each():
            return fn_ph(arrays, jax.device_put(packed_np, pinned_sh))

        variants.update(pinned_view=pinned_view, pinned_put_each=pinned_put_each)
    ms = {k: [] for k in [*variants, "policy_infer"]}
    for v in variants.values():  # warm-up (compiles the update program)
        for _ in range(3):
            np.array(jax.block_until_ready(v()))
    for _ in range(rounds):
        for name, v in variants.items():
            for _ in range(iters):
                t = time.perf_counter()
                out = jax.block_until_ready(v())
                np.array(out)
                ms[name].append((time.perf_counter() - t) * 1e3)
                state["held"] = out if name == "numpy_arg_held" else None
                del out
        for _ in range(iters):
            t = time.perf_counter()
            policy.infer(obs)
            ms["policy_infer"].append((time.perf_counter() - t) * 1e3)
    res |= {"device": jax.devices()[0].device_kind, "iters": iters * rounds,
           "median_ms": {k: float(np.median(v)) for k, v in ms.items()},
           "min_ms": {k: float(np.min(v)) for k, v in ms.items()}}

    def addresses(make, n=20):
        seen = []
        for _ in range(n):
            a = make()
            jax.block_until_ready(a)
            try:
                seen.append(a.unsafe_buffer_pointer())
            except Exception as e:  # noqa: BLE001 - reported, not fatal
                return f"unavailable: {e}"[:200]
            del a
        return len(set(seen))

    res["distinct_addresses_of_20"] = {"pinned_result": addresses(numpy_arg),
                                       "device_put_request": addresses(lambda: jax.device_put(packed_np))}
    for k in ms:
        print(f"{k:<18} median {res['median_ms'][k]:7.3f} ms  min {res['min_ms'][k]:7.3f} ms", flush=True)
    print(f"distinct addresses over 20 calls: {res['distinct_addresses_of_20']}", flush=True)
    if out_path:
        with open(out_path, "w") as f:
            json.dump(res, f, indent=2)
    return res


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None, *sys.argv[2:3])
