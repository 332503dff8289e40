"""Importing jaxgran imports nothing (not even JAX) and changes no setting;
importing its modules after JAX changes no JAX setting and no environment
variable; jaxgran.configure applies the process-wide settings, and the
defaults at the first build do not override an explicit choice (issue 14)."""

import json
import os
import subprocess
import sys

CODE = r"""
import json, os, sys
import jaxgran
assert "jax" not in sys.modules                # importing jaxgran imports nothing
import jax
keys = ("jax_num_cpu_devices", "jax_compilation_cache_dir", "jax_enable_x64",
        "jax_persistent_cache_min_compile_time_secs")
before = {k: getattr(jax.config, k) for k in keys}
env = dict(os.environ)
import jaxgran, jaxgran.engine.runtime as R
import jaxgran.cli, jaxgran.viz.plot, jaxgran.io.export, jaxgran.calibration.signals   # every module
after = {k: getattr(jax.config, k) for k in keys}
assert before == after, (before, after)
assert dict(os.environ) == env, set(os.environ.items()) ^ set(env.items())
done = jaxgran.configure(cpu_devices=2, cache=False)
assert R.ensure_configured() == done           # the first build keeps the user's choice
print(json.dumps(dict(done=done, devices=len(jax.devices()),
                      cache=jax.config.jax_compilation_cache_dir)))
"""


def test_import_changes_nothing_and_configure_applies():
    env = {k: v for k, v in os.environ.items() if k != "TF_CPP_MIN_LOG_LEVEL"}
    r = subprocess.run([sys.executable, "-c", CODE], env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["done"] == {"cpu_devices": 2, "cache_dir": None}
    assert out["devices"] == 2 and not out["cache"]


def test_jax_md_imports_without_jraph_and_absl():
    """jaxgran.model._jaxmd on a machine without jraph and absl (the GPU
    target environment has neither): stand-ins serve jax_md.partition's
    module-level imports, are taken out after, and the neighbour list
    works. Run in a fresh interpreter with both hidden from the import
    system."""
    import subprocess
    import sys
    code = """
import importlib.abc, sys
class Hide(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split('.')[0] in ('jraph', 'absl'):
            raise ModuleNotFoundError(name)
sys.meta_path.insert(0, Hide())
import jax.numpy as jnp
from jaxgran.model._jaxmd import partition, space
assert 'jraph' not in sys.modules and 'absl' not in sys.modules
disp, _ = space.periodic_general(jnp.array([1.0, 1.0]), fractional_coordinates=True)
fn = partition.neighbor_list(disp, jnp.array([1.0, 1.0]), 0.3, format=partition.Dense)
nbrs = fn.allocate(jnp.array([[0.1, 0.1], [0.2, 0.1], [0.7, 0.7]]))
assert int((nbrs.idx[0] < 3).sum()) == 1, nbrs.idx
print('ok')
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]
