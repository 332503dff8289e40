"""Shared test set-up: float64 available, a private packing cache."""
import os
import tempfile

# Before jax is imported: jaxlib logs an ERROR line for every executable it
# loads from the persistent compilation cache (see docs/install.md).
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

# One CPU device per core and the compilation cache, before any test runs a
# JAX computation (after one, the device count can no longer be set).
import jaxgran  # noqa: E402

jaxgran.configure()

# Packings settled by the tests go to a private cache shared by the session.
os.environ.setdefault("JAXGRAN_CACHE", os.path.join(tempfile.gettempdir(), "jaxgran-test-cache"))


import pytest  # noqa: E402


@pytest.fixture
def no_build(monkeypatch):
    """Bad input must be refused before anything is settled or run: every
    front end builds its systems with packing.build_from_specs."""
    import jaxgran.engine.packing as packing

    def fail(*a, **k):
        raise AssertionError("bad input reached build_from_specs (settling/running)")
    monkeypatch.setattr(packing, "build_from_specs", fail)
