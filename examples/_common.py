"""What every example shares: the --quick switch (or QUADMPC_EXAMPLES_QUICK=1) and --out."""
import argparse
import os
from pathlib import Path


def example_args(description, default_out):
    """Parse ``--quick`` (short flights, for CI) and ``--out DIR``; returns the namespace."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", default=os.environ.get("QUADMPC_EXAMPLES_QUICK") == "1",
                   help="short flights (CI); also QUADMPC_EXAMPLES_QUICK=1")
    p.add_argument("--out", type=Path, default=Path(default_out), help="folder for what the example writes")
    return p.parse_args()
