"""Command line: ``jaxgran run | sweep | analyze | show | animate | export |
calibrate | reproduce | presets | diagnose``.

Bad input ends with one line naming the parameter and the allowed range,
exit code 2, no traceback. A run that goes wrong (NaN, explosion, skin
violation) ends with exit code 3 and a message naming the step; what was
written before stays in the file. A run whose output cannot be written (a
full disk) ends with exit code 4 and a message saying what its checkpoint
holds: free space and rerun with --resume (docs/output.md).

The program is ``main`` (``jaxgran.cli.main(argv)`` returns the exit
status; the console script and ``python -m jaxgran.cli`` call it). Its
parts: ``parser`` (the options, built without JAX), ``app`` (dispatch and
the exit statuses), ``common`` (what several commands share) and one
module per command, each a ``command(args)`` that checks its options,
calls one function of the package and prints.
"""

from jaxgran.engine.runtime import before_jax

before_jax()        # a program: its XLA log level before JAX loads (jaxgran.engine.runtime)

from jaxgran.cli.app import main  # noqa: E402
from jaxgran.cli.parser import (DEFAULT_DURATION, DEFAULT_VELOCITY, DEFAULT_WARMUP,  # noqa: E402
                                build_parser)

__all__ = ["main", "build_parser", "DEFAULT_VELOCITY", "DEFAULT_DURATION", "DEFAULT_WARMUP"]
