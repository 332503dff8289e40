"""Import only the jax-md modules jaxgran uses (space, partition, dataclasses).

``import jax_md`` runs its package ``__init__``, which imports every module
(nn pulls in flax and e3nn, rigid_body runs jnp code at import): about 11 s
on the 2-core CPU machine, against 1 s for the three modules we need. When
jax_md has not been imported yet, we register a bare package object with the
right ``__path__`` so that ``jax_md.partition`` and friends import without the
``__init__``. A later ``import jax_md.<module>`` by the user still works; a
user who wants the full package should ``import jax_md`` before jaxgran.
"""

import importlib
import importlib.util
import sys
import types

if "jax_md" not in sys.modules:
    _spec = importlib.util.find_spec("jax_md")
    if _spec is None:
        raise ImportError("jaxgran needs jax-md (pip install jax-md==0.2.29)")
    _pkg = types.ModuleType("jax_md")
    _pkg.__path__ = list(_spec.submodule_search_locations)
    _pkg.__spec__ = _spec
    _pkg.__file__ = _spec.origin
    sys.modules["jax_md"] = _pkg

dataclasses = importlib.import_module("jax_md.dataclasses")
space = importlib.import_module("jax_md.space")
partition = importlib.import_module("jax_md.partition")
