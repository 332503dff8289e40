"""Protocol targets: a list of experiments, each a protocol and what its
runs recorded (format: docs/output.md, "Protocol targets").

A :class:`ProtocolTarget` holds :class:`Experiment` s; an experiment is one
protocol (``jaxgran.engine.protocols``) and its records, one per packing
(repeats), each ``{signal: [T]}`` float64 in CGS with ``time``. Nothing else
is read: no states, no parameters. Two forms on disk, version
``FORMAT_VERSION``:

* HDF5: root attributes ``format = "jaxgran-protocol-target"`` and
  ``version`` (2; version 1, whose ringdowns gave the mode fit's lag as
  ``lag_records`` in samples, is read with that lag converted to
  ``lag_s``), optionally ``preset`` and ``source`` (what made the file,
  written from ``ProtocolTarget.source``; informational: the reader's
  ``source`` is the path it read); ``/experiments/<i>`` groups with the
  attribute ``protocol`` (the protocol as JSON) and
  ``/experiments/<i>/records/<j>/<signal>`` datasets;
* CSV: one file per record, with the lines ``# format =
  jaxgran-protocol-target``, ``# version = 2``, ``# protocol = {...}``
  (JSON) and ``# experiment = <label>`` (records of one experiment share
  the label and the protocol), an optional ``# units = cgs``, then a
  header naming the columns and one row per sample
  (``targets.parse_csv``).

Bad input raises ``ParameterError`` with one line naming the file and the
problem (the CLI prints it and exits 2).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from jaxgran.engine import protocols as PR
from jaxgran.model.params import ParameterError
from jaxgran.calibration.targets import check_signals, parse_csv

__all__ = ["Experiment", "ProtocolTarget", "read_protocol_target", "write_protocol_target",
           "write_protocol_csv", "select_experiments", "record_step", "FORMAT", "FORMAT_VERSION"]

FORMAT = "jaxgran-protocol-target"
FORMAT_VERSION = 2


@dataclasses.dataclass
class Experiment:
    """One protocol and its records (``records[j][signal]``: ``[T_j]``)."""
    protocol: object
    records: list
    label: str = ""


@dataclasses.dataclass
class ProtocolTarget:
    experiments: list
    preset: str | None = None
    source: str = ""

    def kinds(self) -> list:
        return [e.protocol.kind for e in self.experiments]


def _check_record(protocol, rec: dict, where: str) -> dict:
    missing = [c for c in protocol.signals if c not in rec]
    if missing:
        raise ParameterError(f"{where}: missing signal {missing[0]!r}; a {protocol.kind} record "
                             f"needs {', '.join(protocol.signals)}")
    return check_signals(rec, protocol.signals, where, min_samples=16)


def _protocol(text: str, where: str, version: int = FORMAT_VERSION, record_dt=None):
    try:
        d = json.loads(text)
    except (TypeError, ValueError):
        raise ParameterError(f"{where}: protocol is not JSON: {str(text)[:60]!r}") from None
    if not isinstance(d, dict):
        raise ParameterError(f"{where}: protocol must be a JSON object with a 'kind'")
    if version == 1 and d.get("kind") == "ringdown" and record_dt:
        # Version 1 gave the mode fit's lag in samples of the file's records.
        d["lag_s"] = int(d.pop("lag_records", 20)) * float(record_dt)
    try:
        return PR.from_dict(d)
    except TypeError as e:
        raise ParameterError(f"{where}: {e}") from None
    except ParameterError as e:
        raise ParameterError(f"{where}: {e}") from None


def record_step(t):
    """The sampling step of a record's ``time`` (None where there is none
    to read: the record's own check then names the problem)."""
    t = np.asarray(t if t is not None else [], np.float64)
    return float((t[-1] - t[0]) / (len(t) - 1)) if t.ndim == 1 and len(t) > 1 else None


def _version(v, where):
    try:
        v = int(v)
    except (TypeError, ValueError):
        raise ParameterError(f"{where}: version {v!r} is not an integer") from None
    if v not in (1, FORMAT_VERSION):
        raise ParameterError(f"{where}: protocol target version {v}; this jaxgran reads "
                             f"versions 1 and {FORMAT_VERSION}")
    return v


def write_protocol_target(path, target: ProtocolTarget) -> None:
    """The HDF5 form (module docstring)."""
    import h5py
    with h5py.File(path, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["version"] = FORMAT_VERSION
        if target.preset:
            f.attrs["preset"] = target.preset
        if target.source:
            f.attrs["source"] = target.source
        for i, e in enumerate(target.experiments):
            g = f.create_group(f"experiments/{i}")
            g.attrs["protocol"] = json.dumps(PR.as_dict(e.protocol))
            g.attrs["label"] = e.label or str(i)
            for j, r in enumerate(e.records):
                for k in e.protocol.signals:
                    g[f"records/{j}/{k}"] = np.asarray(r[k], np.float64)


def write_protocol_csv(folder, target: ProtocolTarget) -> list:
    """The CSV form, one file per record in ``folder``; returns the paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, e in enumerate(target.experiments):
        for j, r in enumerate(e.records):
            p = folder / f"exp{i}_rec{j}.csv"
            cols = list(e.protocol.signals)
            a = np.stack([np.asarray(r[k], np.float64) for k in cols], 1)
            head = (f"# format = {FORMAT}\n# version = {FORMAT_VERSION}\n"
                    f"# protocol = {json.dumps(PR.as_dict(e.protocol))}\n"
                    f"# experiment = {e.label or i}\n# units = cgs\n" + ",".join(cols) + "\n")
            p.write_text(head + "\n".join(",".join(repr(float(x)) for x in row) for row in a)
                         + "\n")
            paths.append(p)
    return paths


def _read_hdf5(path) -> ProtocolTarget:
    from jaxgran.io.hdf5 import open_hdf5
    with open_hdf5(path) as f:
        if f.attrs.get("format") != FORMAT:
            raise ParameterError(f"{path}: not a protocol target (no format = {FORMAT!r} "
                                 "attribute; docs/output.md)")
        version = _version(f.attrs.get("version"), str(path))
        if "experiments" not in f or not len(f["experiments"]):
            raise ParameterError(f"{path}: no /experiments")
        exps = []
        for name in sorted(f["experiments"], key=lambda s: int(s) if s.isdigit() else s):
            g = f["experiments"][name]
            where = f"{path} experiment {name}"
            if "records" not in g or not len(g["records"]):
                raise ParameterError(f"{where}: no records")
            first = g["records"][sorted(g["records"])[0]]
            pr = _protocol(g.attrs.get("protocol"), where, version,
                           record_step(first["time"][()] if "time" in first else None))
            recs = [_check_record(pr, {k: g["records"][j][k][()] for k in g["records"][j]},
                                  f"{where} record {j}")
                    for j in sorted(g["records"], key=lambda s: int(s) if s.isdigit() else s)]
            exps.append(Experiment(pr, recs, str(g.attrs.get("label", name))))
        preset = f.attrs.get("preset")
    return ProtocolTarget(exps, preset=str(preset) if preset is not None else None,
                          source=str(path))


def _read_csvs(paths) -> ProtocolTarget:
    groups = {}
    for p in paths:
        meta, header, a = parse_csv(p)
        for key in ("format", "version", "protocol", "experiment"):
            if key not in meta:
                raise ParameterError(f"{p}: no '# {key} = ...' line (docs/output.md, protocol "
                                     "targets)")
        if meta["format"][0] != FORMAT:
            raise ParameterError(f"{p}:{meta['format'][1]}: format must be {FORMAT}")
        version = _version(meta["version"][0], f"{p}:{meta['version'][1]}")
        cols = {c: a[:, i] for i, c in enumerate(header)}
        pr = _protocol(meta["protocol"][0], f"{p}:{meta['protocol'][1]}", version,
                       record_step(cols.get("time")))
        label = meta["experiment"][0]
        rec = _check_record(pr, cols, str(p))
        if label in groups and groups[label][0] != pr:
            raise ParameterError(f"{p}: experiment {label!r} has another protocol in "
                                 f"{groups[label][2]}")
        groups.setdefault(label, (pr, [], str(p)))[1].append(rec)
    return ProtocolTarget([Experiment(pr, recs, lab) for lab, (pr, recs, _) in groups.items()],
                          source=",".join(str(p) for p in paths))


def read_protocol_target(paths) -> ProtocolTarget:
    """One HDF5 file, or CSV files (one per record), in the protocol target
    format (module docstring)."""
    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    if not paths:
        raise ParameterError("no target file given")
    for p in paths:
        if not p.exists():
            raise ParameterError(f"{p}: no such file")
    if len(paths) == 1 and paths[0].suffix.lower() != ".csv":
        return _read_hdf5(paths[0])
    if any(p.suffix.lower() != ".csv" for p in paths):
        raise ParameterError("several target files must all be CSV files (one per record)")
    return _read_csvs(paths)


def select_experiments(target: ProtocolTarget, labels) -> ProtocolTarget:
    """``target`` with only the experiments named in ``labels`` (their
    ``label`` s, in the target's order): what a subset of the experiments
    pins, e.g. a steady-shear-only target from one that also holds
    ringdowns. An unknown, repeated or empty selection raises
    ``ParameterError`` naming the labels allowed."""
    labels = list(labels)
    have = [e.label for e in target.experiments]
    if not labels:
        raise ParameterError(f"no experiment selected; the target's are: {', '.join(have)}")
    for lab in labels:
        if lab not in have:
            raise ParameterError(f"experiment {lab!r} is not in the target; its experiments "
                                 f"are: {', '.join(have)}")
        if labels.count(lab) > 1:
            raise ParameterError(f"experiment {lab!r} selected twice")
    return dataclasses.replace(target, experiments=[e for e in target.experiments
                                                    if e.label in labels])


def is_protocol_target(paths) -> bool:
    """Whether ``paths`` are in the protocol target format (an HDF5 file with
    its ``format`` attribute, or CSV files with a ``# format`` line)."""
    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    if not paths or not paths[0].exists():
        return False
    p = paths[0]
    if p.suffix.lower() == ".csv":
        with open(p, encoding="utf-8", errors="replace") as f:
            return any(line.startswith("# format") and FORMAT in line for line in f)
    try:
        import h5py
        with h5py.File(p, "r") as f:
            return f.attrs.get("format") == FORMAT
    except OSError:
        return False


def records_from_run(protocol, signals: dict, members) -> list:
    """The records of ``members`` (indices into the batch) from a protocol
    program's signals (``[B, T]`` per name): what an experiment records."""
    return [{k: np.asarray(signals[k][b], np.float64) for k in protocol.signals}
            for b in members]

