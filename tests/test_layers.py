"""The house: a folder per layer, each importing only the layers below it,
and no import cycle between modules (function-local imports included, so
that none can hide a cycle). docs/architecture.md draws the same order."""

import ast
from pathlib import Path

import jaxgran

ROOT = Path(jaxgran.__file__).parent
# Lowest first. A module may import its own layer and those before it.
LAYERS = ["model", "io", "analysis", "engine", "calibration", "viz", "cli"]
TOP = {"jaxgran": -1, "jaxgran._version": -1, "jaxgran.reference": len(LAYERS)}


def _modules():
    out = {}
    for p in sorted(ROOT.rglob("*.py")):
        rel = p.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _layer(mod):
    if mod in TOP:
        return TOP[mod]
    return LAYERS.index(mod.split(".")[1])


def _imports(mod, path, known):
    """Every jaxgran module that ``mod`` imports, anywhere in its source."""
    tree = ast.parse(path.read_text())
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for n in names:
            while n and n not in known:
                n = n.rpartition(".")[0]
            if n and n != mod and n.startswith("jaxgran."):
                found.add(n)
    return found


def _graph():
    mods = _modules()
    return {m: _imports(m, p, mods) for m, p in mods.items()}


def test_every_module_sits_in_a_layer():
    for m in _modules():
        assert m in TOP or m.split(".")[1] in LAYERS, f"{m} is in no layer of {LAYERS}"


def test_no_import_from_a_higher_layer():
    bad = [f"{m} ({LAYERS[_layer(m)] if 0 <= _layer(m) < len(LAYERS) else 'top'}) imports {d}"
           for m, deps in _graph().items() for d in sorted(deps)
           if not d.endswith("_version") and _layer(d) > _layer(m)
           and d.count(".") > 1]
    assert not bad, "\n".join(bad)


def test_no_import_cycle():
    g = _graph()
    # Packages (their __init__) only hold docstrings: leave them out of the graph.
    g = {m: {d for d in ds if d in g and d.count(".") > 1} for m, ds in g.items()
         if m.count(".") > 1}
    seen, stack, cycles = set(), [], []

    def visit(m):
        if m in stack:
            cycles.append(stack[stack.index(m):] + [m])
            return
        if m in seen:
            return
        seen.add(m)
        stack.append(m)
        for d in sorted(g.get(m, ())):
            visit(d)
        stack.pop()

    for m in sorted(g):
        visit(m)
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


def test_subpackages_import_nothing():
    """``import jaxgran`` imports nothing, JAX included: neither may a library
    folder's __init__ (only a docstring). The command line's package is a
    program, not a library layer: its __init__ holds the entry point."""
    for p in ROOT.rglob("__init__.py"):
        if p.parent in (ROOT, ROOT / "cli"):
            continue
        tree = ast.parse(p.read_text())
        assert all(isinstance(n, ast.Expr) for n in tree.body), f"{p} does more than document"


def _scripts():
    top = ROOT.parent
    return sorted(p for d in ("experiments", "benchmarks", "notebooks") for p in (top / d).rglob("*.py"))


def test_scripts_use_only_public_names_and_no_exec():
    """experiments/, benchmarks/ and notebooks/ use the package as a user
    would: no private name of a jaxgran module (imported or reached as an
    attribute of one), no exec or eval of source."""
    bad = []
    for p in _scripts():
        tree = ast.parse(p.read_text())
        aliases = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                aliases |= {(a.asname or a.name).split(".")[0] for a in node.names
                            if a.name.startswith("jaxgran")}
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("jaxgran"):
                for a in node.names:
                    if a.name.startswith("_"):
                        bad.append(f"{p.name}:{node.lineno} imports {a.name}")
                    aliases.add(a.asname or a.name)
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") \
                    and not node.attr.startswith("__"):
                base = node.value
                while isinstance(base, ast.Attribute):
                    base = base.value
                if isinstance(base, ast.Name) and base.id in aliases:
                    bad.append(f"{p.name}:{node.lineno} uses {ast.unparse(node)}")
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                    and node.func.id in ("exec", "eval"):
                bad.append(f"{p.name}:{node.lineno} calls {node.func.id}")
    assert not bad, "\n".join(bad)
