"""What every example shares: ``--quick`` (or ``QUADMPC_EXAMPLES_QUICK=1``) and ``--out DIR``."""
import argparse
import os
from pathlib import Path

QUICK_ENV = "QUADMPC_EXAMPLES_QUICK"
"""The environment variable that makes every example run short (CI sets it to 1)."""


def example_args(description, default_out, add_arguments=None):
    """Parse ``--quick`` (short flights, for CI), ``--out DIR`` and what ``add_arguments(parser)``
    adds; returns the namespace."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", default=os.environ.get(QUICK_ENV) == "1",
                   help=f"short flights (CI); also {QUICK_ENV}=1")
    p.add_argument("--out", type=Path, default=Path(default_out), help="folder for what the example writes")
    if add_arguments is not None:
        add_arguments(p)
    return p.parse_args()
