"""pybullet, imported once with its start-up banner discarded.

The C extension writes "pybullet build time ..." when imported (to stderr in
the pinned versions, to stdout in older ones), in every simulator process:
it would corrupt machine-readable output such as `roar sim objects --json`,
and it is not ROAR's to print.
"""

from __future__ import annotations

import os
import sys


def _import_quietly():
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    sink = os.open(os.devnull, os.O_WRONLY)
    for fd in saved:
        os.dup2(sink, fd)
    try:
        import pybullet
    finally:
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
        os.close(sink)
    return pybullet


pb = _import_quietly()
