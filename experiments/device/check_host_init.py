"""GPU check of the benchmark init (about a minute of device time): the full-size stage-2 TrainState
built with ``Trainer.init(params_on=...)``, timed, for each ``params_on`` given (default: "host", the
sweep's default, which draws the params with the CPU backend and copies them over). JSON to argv[1].

    python -m experiments.device.check_host_init OUT.json [host|device ...]
"""

import dataclasses
import json
import sys
import time

import jax

from wam_jax import configs
from wam_jax.train import bench, sharding
from wam_jax.train.loop import Trainer

out_path, modes = sys.argv[1], sys.argv[2:] or ["host"]
cfg = configs.get_config("cosmos2b")
mesh_cfg = dataclasses.replace(cfg.mesh, data=1, fsdp=-1, tensor=1)
cfg = dataclasses.replace(cfg, mesh=mesh_cfg)
mesh = sharding.make_mesh(mesh_cfg, jax.devices()[:1])
out = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "runs": []}
for mode in modes:
    t0 = time.perf_counter()
    tr = Trainer(cfg, 2, mesh, bench._table_spec(cfg))
    t1 = time.perf_counter()
    state = jax.block_until_ready(tr.init(jax.random.PRNGKey(0), "unsafe_rbg", params_on=mode))
    t2 = time.perf_counter()
    gib = sum(x.nbytes for x in jax.tree.leaves(state)) / 2**30
    run = {"params_on": mode, "trainer_s": t1 - t0, "init_s": t2 - t1, "state_gib": gib,
           "devices": sorted({str(d) for x in jax.tree.leaves(state) for d in x.devices()})}
    print(json.dumps(run), flush=True)
    out["runs"].append(run)
    del state
    jax.clear_caches()
with open(out_path, "w") as f:
    json.dump(out, f, indent=1)
