"""A batch over JAX's multi-process runtime (jax.distributed): two local
processes of one CPU device each run one sharded batch with ``jaxgran.run``
(no output file), and the signals equal those of one process sharding the
same batch over two local devices. Gloo carries the host gathers
(io.host.to_host)."""

import json
import os
import socket
import subprocess
import sys

import numpy as np

import jaxgran
from jaxgran.engine.runner import Runner

N_REC = 20

WORKER = r"""
import json, sys
import jaxgran
import jax
jax.config.update("jax_cpu_collectives_implementation", "gloo")
jax.distributed.initialize(coordinator_address=sys.argv[1], num_processes=2,
                           process_id=int(sys.argv[2]))
from jaxgran.engine.runner import Runner
s = jaxgran.build_sweep(["small"], [8, 120], verbose=False)
assert Runner(s, verbose=False).n_devices == 2 and jax.local_device_count() == 1
n = int(sys.argv[3])
rec = s.config.record_every
res = jaxgran.run(s, duration=(n - 0.5) * rec * s.spec["dt"], chunk_steps=n * rec,
                  progress=False, verbose=False)
assert res.final_state["pos"].shape[0] == 2
if jax.process_index() == 0:
    print("SIGNALS " + json.dumps({k: v.tolist() for k, v in res.signals.items()}), flush=True)
"""


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_two_processes_equal_one():
    # The reference first: it also settles the packings into the test cache,
    # so the two workers only read it.
    system = jaxgran.build_sweep(["small"], [8, 120], verbose=False)
    ref = Runner(system, verbose=False).chunk(N_REC)
    assert np.all(np.isfinite(ref["cover_force_x"])) and np.ptp(ref["cover_force_x"]) > 0
    addr = f"localhost:{_free_port()}"
    env = dict(os.environ, JAXGRAN_CPU_DEVICES="1")
    procs = [subprocess.Popen([sys.executable, "-c", WORKER, addr, str(i), str(N_REC)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    line = [ln for ln in outs[0][0].splitlines() if ln.startswith("SIGNALS ")]
    assert len(line) == 1, outs[0][0][-2000:]
    got = json.loads(line[0][len("SIGNALS "):])
    assert got.keys() == ref.keys()
    for k in ref:
        np.testing.assert_allclose(np.asarray(got[k]), ref[k], rtol=1e-6, atol=1e-12, err_msg=k)
