"""Compiled programs shared by every Runner and System of one static set-up
in this process (``shared_program``, ``clear_programs``)."""

from __future__ import annotations

import collections


# Compiled chunk programs, shared by every Runner of the same static set-up
# in this process (a notebook cell run again, the runs of one command, the
# calibrators' rebuilt batches): without this each new Runner traces and
# lowers its program again, 1.6 s for the small cell even when the XLA
# cache holds the executable (docs/performance.md 5). Kept: the last
# PROGRAMS_KEPT set-ups.
PROGRAMS_KEPT = 32


_programs: collections.OrderedDict = collections.OrderedDict()


def shared_program(key, make):
    """The program stored under ``key``, else ``make()`` stored under it.
    Stored programs hold their executables (and the first Runner's lists'
    template) until :func:`clear_programs` or until PROGRAMS_KEPT newer
    set-ups push them out."""
    f = _programs.pop(key, None)
    if f is None:
        f = make()
    _programs[key] = f
    while len(_programs) > PROGRAMS_KEPT:
        _programs.popitem(last=False)
    return f


def clear_programs():
    """Forget the shared programs (their device memory is freed with them)."""
    _programs.clear()
