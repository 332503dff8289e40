"""Where the test suite's time goes: XLA compiles per test, as a pytest plugin
and a summary.

The suite is over its 15 minutes on the 2-core machine (docs/performance.md
9), and most of its time is compiling: every test that runs a new shape, a
new dtype or a new static option pays for its programs, and the persistent
cache (jaxgran.engine.runtime) helps only where two tests run the same
program. This measures it, so that a cut goes where the time is.

Run the suite with the plugin (each worker writes a tab-separated log
``$SUITE_COMPILES.<pid>``)::

    SUITE_COMPILES=/tmp/cl/log python3 -m pytest -q tests -p benchmarks.suite_compiles

then summarise the logs into a JSON (per test: its call/setup time, its XLA
compile time and count, its persistent-cache hits, its largest programs)::

    python3 benchmarks/suite_compiles.py --logs /tmp/cl --out compiles.json

A log line is ``C<TAB>test<TAB>program<TAB>seconds<TAB>shapes`` (a compile),
``H<TAB>test<TAB>program`` (a persistent-cache hit) or
``D<TAB>test<TAB>phase<TAB>seconds`` (pytest's duration of a phase); JAX
logs a hit's load as a compile as well, so the compile line right after a
hit is counted as its load (``load_s``), not as a compile. A test
that runs a subprocess (the CLI's fresh-process tests, notebooks) compiles in
that process: its compiles are not in the log, only its duration.
"""
from __future__ import annotations

import argparse
import collections
import json
import logging
import os
import re
import sys
from pathlib import Path

_COMPILED = re.compile(r"Finished XLA compilation of (.*) in ([\d.e+-]+) sec")
_HIT = re.compile(r"Persistent compilation cache hit for '([^']*)'")
_now = {"test": "collection", "shapes": ""}
_log = None
_durations = True


class _Handler(logging.Handler):
    def emit(self, record):
        msg = record.getMessage()
        m = _COMPILED.match(msg)
        if m:
            _log.write(f"C\t{_now['test']}\t{m.group(1)}\t{m.group(2)}\t{_now['shapes']}\n")
        elif msg.startswith("Compiling "):
            _now["shapes"] = msg[:200].replace("\t", " ").replace("\n", " ")
        else:
            m = _HIT.match(msg)
            if m:
                _log.write(f"H\t{_now['test']}\t{m.group(1)}\n")


def pytest_configure(config):
    global _log, _durations
    import jax
    # Under pytest-xdist the controller sees every worker's reports again:
    # durations from the workers only (and from a run without workers).
    _durations = not (getattr(config.option, "numprocesses", None)
                      and "PYTEST_XDIST_WORKER" not in os.environ)
    base = os.environ.get("SUITE_COMPILES")
    if not base:
        raise SystemExit("benchmarks.suite_compiles: set SUITE_COMPILES to the log's path prefix")
    Path(base).parent.mkdir(parents=True, exist_ok=True)
    _log = open(f"{base}.{os.getpid()}", "w", buffering=1)
    jax.config.update("jax_log_compiles", True)
    handler = _Handler(level=logging.DEBUG)
    # JAX logs compiles under jax._src.*: one handler on their parent, so
    # that each record is seen once; DEBUG only where the compile and
    # cache-hit records come from (on the parent it would turn on every
    # JAX module's debug records)
    logging.getLogger("jax").addHandler(handler)
    for name in ("jax._src.dispatch", "jax._src.interpreters.pxla", "jax._src.compiler",
                 "jax._src.compilation_cache"):
        logging.getLogger(name).setLevel(logging.DEBUG)


def pytest_runtest_logstart(nodeid, location):
    _now["test"] = nodeid


def pytest_runtest_logreport(report):
    if _log is not None and _durations:
        _log.write(f"D\t{report.nodeid}\t{report.when}\t{report.duration:.3f}\n")


def _logs(folder) -> list:
    """The plugin's logs in ``folder``: ``<prefix>.<pid>``."""
    return sorted(p for p in Path(folder).iterdir() if re.fullmatch(r".+\.\d+", p.name))


def summarise(folder) -> dict:
    """The JSON of the module docstring from every log under ``folder``."""
    tests = collections.defaultdict(lambda: dict(seconds=0.0, compile_s=0.0, compiles=0,
                                                 hits=0, load_s=0.0, programs=[]))
    for path in _logs(folder):
        hit = False
        for line in path.read_text().splitlines():
            p = line.split("\t")
            t = tests[p[1]]
            if p[0] == "C" and hit:
                # JAX times a persistent-cache hit as a compile too (the
                # timer wraps compile_or_get_cached): the load, not a compile
                hit = False
                t["load_s"] += float(p[3])
            elif p[0] == "C":
                s = float(p[3])
                t["compile_s"] += s
                t["compiles"] += 1
                if s >= 1.0:
                    t["programs"].append(dict(program=p[2], seconds=s,
                                              shapes=p[4] if len(p) > 4 else ""))
            elif p[0] == "H":
                t["hits"] += 1
                hit = True
            elif p[0] == "D":
                t["seconds"] += float(p[3])
    for t in tests.values():
        t["programs"].sort(key=lambda d: -d["seconds"])
    files = collections.defaultdict(lambda: dict(seconds=0.0, compile_s=0.0))
    for name, t in tests.items():
        f = files[name.split("::")[0]]
        f["seconds"] += t["seconds"]
        f["compile_s"] += t["compile_s"]
    total = {k: sum(t[k] for t in tests.values()) for k in ("seconds", "compile_s", "compiles",
                                                             "hits", "load_s")}
    order = lambda d: dict(sorted(d.items(), key=lambda kv: -kv[1]["seconds"]))
    return dict(total=total, files=order(files), tests=order(tests))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", required=True, help="the folder of the plugin's logs")
    ap.add_argument("--out", required=True, help="the summary (JSON)")
    args = ap.parse_args(argv)
    if not (Path(args.logs).is_dir() and _logs(args.logs)):
        print(f"--logs: no plugin log in {args.logs}", file=sys.stderr)
        return 2
    res = summarise(args.logs)
    Path(args.out).write_text(json.dumps(res, indent=1))
    tot = res["total"]
    print(f"{tot['seconds']:.1f} s of tests, {tot['compile_s']:.1f} s of it XLA compiles "
          f"({tot['compiles']} programs; {tot['hits']} persistent-cache hits, loaded in "
          f"{tot['load_s']:.1f} s)")
    for name, t in list(res["tests"].items())[:15]:
        print(f"  {t['seconds']:7.1f} s  compile {t['compile_s']:6.1f} s  {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
