"""The persistent XLA compilation cache (jaxgran/engine/runtime.py): a corrupt or
foreign entry costs a recompile, not a crash or a wrong result, and is
replaced; the cache folder is keyed by jaxlib version and the host's CPU
features.

Real processes with a private cache folder: fill it, damage every entry,
run again, compare the signals with the first run.
"""

import hashlib
import os
import random
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
from jax._src.compilation_cache import decompress_executable

import jaxgran
import jaxgran.io.hdf5 as jio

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
    return sorted((Path(cache) / jaxgran.engine.runtime.host_key()).glob("*-cache"))


def _same(a, b):
    for grp in ("signals", "final_state"):
        assert set(a[grp]) == set(b[grp])
        for k in a[grp]:
            assert np.array_equal(a[grp][k], b[grp][k], equal_nan=True), (grp, k)


def _stamp(entry):
    return entry.with_name(entry.name[:-len("-cache")] + "-jaxgran")


def _stamped(entries, *, all_of_them=True):
    """Every entry a readable executable with the digest jaxgran wrote beside
    it. ``all_of_them=False``: an entry may be missing -- JAX writes only
    programs that took 0.5 s or more to compile (jaxgran.engine.runtime), and a
    recompile near that threshold can fall below it -- but one at least is
    there."""
    present = [p for p in entries if all_of_them or p.exists()]
    assert present, entries
    for p in present:
        data = p.read_bytes()
        assert decompress_executable(data), p
        key = p.name[:-len("-cache")]
        assert _stamp(p).read_text() == hashlib.sha256(key.encode() + b"\0" + data).hexdigest(), p


def test_corrupt_and_foreign_entries_cost_a_recompile_and_are_replaced(tmp_path):
    """Two rounds of damage to every entry, each followed by a run whose
    signals and final state equal the first run's, the entries then
    recompiled and stamped again: a foreign entry (a valid executable of
    another program under this key: it would run) and a truncated one (a
    kill while JAX wrote it); then random bytes and a valid compressed
    stream that holds no executable."""
    cache = tmp_path / "xla"
    first, _ = _run(cache, tmp_path / "a.h5")
    entries = _entries(cache)
    assert len(entries) >= 2, list(cache.rglob("*"))
    _stamped(entries)
    good = {p: p.read_bytes() for p in entries}
    rng = random.Random(0)
    damage = [
        (lambda i, p: good[entries[(i + 1) % len(entries)]],
         lambda i, p: good[p][:len(good[p]) // 3]),
        (lambda i, p: rng.randbytes(len(good[p])),
         lambda i, p: zlib.compress(rng.randbytes(4096))),
    ]
    for k, kinds in enumerate(damage):
        for i, p in enumerate(entries):
            p.write_bytes(kinds[i % 2](i, p))
        again, _ = _run(cache, tmp_path / f"run{k}.h5")
        _same(first, again)
        _stamped(entries, all_of_them=False)


def test_cache_folder_is_keyed_by_host():
    key = jaxgran.engine.runtime.host_key()
    jaxgran.engine.runtime.ensure_configured()
    import jax
    import jaxlib
    assert key.startswith(f"jaxlib-{jaxlib.__version__}-")
    assert jax.config.jax_compilation_cache_dir.endswith(key) or \
        os.environ.get("JAXGRAN_XLA_CACHE") == "0"
