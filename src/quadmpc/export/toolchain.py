"""The host C compiler and the flags of every host build of an export (shared by the
generator, which runs DAQP's setup on the host, and :mod:`.build`)."""
from __future__ import annotations

import os
import shutil

__all__ = ["find_cc", "C_FLAGS"]

C_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-math-errno", "-Wall", "-Wno-unused-function")
"""Flags of every host build (``-ffp-contract=off``: no fused multiply-adds, so that the sums
are the ones the C source writes; ``-fno-math-errno``: sqrt and friends set no errno, as on a
microcontroller; it changes no result)."""


def find_cc():
    """The host C compiler (``$CC``, else ``cc``, ``gcc``, ``clang``) or None."""
    for name in filter(None, (os.environ.get("CC"), "cc", "gcc", "clang")):
        path = shutil.which(name)
        if path:
            return path
    return None
