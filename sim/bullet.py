"""pybullet, imported once with its start-up banner sent to stderr.

The C extension prints "pybullet build time ..." on stdout when imported,
which would corrupt machine-readable output such as `roar sim objects --json`.
"""

from __future__ import annotations

import os
import sys


def _import_quietly():
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        import pybullet
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
    return pybullet


pb = _import_quietly()
