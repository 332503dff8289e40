"""The persistent XLA compilation cache (jaxgran/runtime.py): a corrupt
entry costs a recompile, not a crash or a wrong result, and is replaced; the
cache folder is keyed by jaxlib version and the host's CPU features.

Real processes with a private cache folder: fill it, damage every entry,
run again, compare the signals with the first run.
"""

import os
import random
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
from jax._src.compilation_cache import decompress_executable

import jaxgran
import jaxgran.io as jio

REPO = Path(__file__).resolve().parents[1]
# One short recorded chunk of the small preset (K=0, as in
# tests/test_kill_resume.py).
ARGS = ["run", "--preset", "small", "--set", "K=0", "--duration", "0.0015", "--warmup", "0",
        "--chunk-steps", "400", "--quiet", "--overwrite"]


def _run(cache, out):
    env = dict(os.environ, JAXGRAN_XLA_CACHE_DIR=str(cache),
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("JAXGRAN_XLA_CACHE", None)
    r = subprocess.run([sys.executable, "-m", "jaxgran.cli", *ARGS, "--out", str(out)],
                       capture_output=True, text=True, timeout=600, env=env, cwd=out.parent)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    return jio.read(out), r.stderr


def _entries(cache):
    return sorted((Path(cache) / jaxgran.runtime.host_key()).glob("*-cache"))


def _same(a, b):
    for grp in ("signals", "final_state"):
        assert set(a[grp]) == set(b[grp])
        for k in a[grp]:
            assert np.array_equal(a[grp][k], b[grp][k], equal_nan=True), (grp, k)


def test_corrupt_entries_cost_a_recompile_and_are_replaced(tmp_path):
    cache = tmp_path / "xla"
    first, _ = _run(cache, tmp_path / "a.h5")
    entries = _entries(cache)
    assert len(entries) >= 2, list(cache.rglob("*"))
    good = {p: p.read_bytes() for p in entries}
    rng = random.Random(0)
    # Truncated (a kill while JAX wrote it), random bytes, and a valid
    # compressed stream that holds no executable.
    for i, p in enumerate(entries):
        kind = i % 3
        if kind == 0:
            p.write_bytes(good[p][:len(good[p]) // 3])
        elif kind == 1:
            p.write_bytes(rng.randbytes(len(good[p])))
        else:
            p.write_bytes(zlib.compress(rng.randbytes(4096)))
    second, err = _run(cache, tmp_path / "b.h5")
    _same(first, second)
    # Replaced by the recompile: a third run reads them all back.
    for p in entries:
        assert p.exists() and p.read_bytes() != b"", p
        assert decompress_executable(p.read_bytes()), p
    third, err3 = _run(cache, tmp_path / "c.h5")
    _same(first, third)
    assert "Error reading persistent compilation cache" not in err3, err3[-2000:]


def test_cache_folder_is_keyed_by_host():
    key = jaxgran.runtime.host_key()
    jaxgran.runtime.ensure_configured()
    import jax
    import jaxlib
    assert key.startswith(f"jaxlib-{jaxlib.__version__}-")
    assert jax.config.jax_compilation_cache_dir.endswith(key) or \
        os.environ.get("JAXGRAN_XLA_CACHE") == "0"
