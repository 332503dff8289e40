"""Import only the jax-md modules jaxgran uses (space, partition, dataclasses).

``import jax_md`` runs its package ``__init__``, which imports every module
(nn pulls in flax and e3nn, rigid_body runs jnp code at import): about 11 s
on the 2-core CPU machine, against 1 s for the three modules we need. When
jax_md has not been imported yet, we register a bare package object with the
right ``__path__`` so that ``jax_md.partition`` and friends import without the
``__init__``. A later ``import jax_md.<module>`` by the user still works; a
user who wants the full package should ``import jax_md`` before jaxgran.

The package ``__init__`` is also what breaks on jax >= 0.11.1 (flax 0.12.8
imports a ``jax.experimental.hijax`` name that jax removed: jax-md issue
423, flax issue 5596); the three modules themselves import only names that
jax 0.11.0 still has (``jax.core.ShapedArray``, ``jax.tree_util``,
``jax.extend.backend``; checked in jax's source at the 0.11.0 tag,
docs/install.md). ``jax_md.partition`` imports ``jraph`` (for one return
annotation, ``to_jraph``'s) and ``absl.logging`` at module level: where
either is not installed (the GPU target environment has neither jax-md nor
jraph) a stand-in is put in ``sys.modules`` for that import only and taken
out after, so that a later real install is not shadowed; jaxgran never
calls ``to_jraph``.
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


def _installed(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):            # a finder that refuses it, a None entry
        return False


def _stand_ins() -> list:
    """Stand-ins for the modules ``jax_md.partition`` imports but jaxgran does
    not use, where they are not installed: the names put in ``sys.modules``."""
    if "jax_md.partition" in sys.modules:
        return []
    made = []
    if "jraph" not in sys.modules and not _installed("jraph"):
        jraph = types.ModuleType("jraph")

        class GraphsTuple:                       # partition.to_jraph's annotation only
            def __init__(self, *a, **k):
                raise ImportError("jax_md.partition.to_jraph needs jraph (pip install jraph)")
        jraph.GraphsTuple = GraphsTuple
        sys.modules["jraph"] = jraph
        made.append("jraph")
    if "absl" not in sys.modules and not _installed("absl"):
        import logging
        absl = types.ModuleType("absl")
        absl.logging = logging.getLogger("jax_md")
        sys.modules["absl"], sys.modules["absl.logging"] = absl, absl.logging
        made += ["absl.logging", "absl"]
    return made


_made = _stand_ins()
try:
    dataclasses = importlib.import_module("jax_md.dataclasses")
    space = importlib.import_module("jax_md.space")
    partition = importlib.import_module("jax_md.partition")
finally:
    for _name in _made:
        sys.modules.pop(_name, None)
