"""The float32 C export of ``proposed`` over the paper's Tables 3, 4, 5 and 7.

For each table's scenario, flies the float32 export in quadmpc's loop (``quadmpc sil
SCENARIO --float32``) beside the Python controller (the double-precision law; the double
build equals it to round-off, tests/test_export_c.py) and checks every MSE cell: within 10 %
of the Python controller's, or within 1e-6 m^2 where the cell is below that. A table whose
controller the export does not transcribe is reported with the reason.

    python benchmarks/export_c_float32_tables.py [--seed 0]
"""
import argparse
import tempfile

import numpy as np

from quadmpc.export import ExportError
from quadmpc.export.sil import software_in_the_loop
from quadmpc.scenarios import SCENARIOS

TABLES = {"Table 3": "aggressive", "Table 4": "lemniscate", "Table 5": "acrobatic", "Table 7": "aggressive-disturbed"}
REL, ABS = 0.10, 1e-6


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    failed = 0
    for table, name in TABLES.items():
        try:
            r = software_in_the_loop(SCENARIOS[name], "proposed", float32=True, seed=a.seed,
                                     build_dir=tempfile.mkdtemp(prefix="quadmpc-f32-"))
        except ExportError as e:
            print(f"{table} ({name}): not exported: {e}")
            continue
        worst = 0.0
        for w, mse in r.python.mse.items():
            if mse is None:
                continue
            gap = np.abs(np.asarray(r.c.mse[w]) - np.asarray(mse))
            ok = (gap <= REL * np.asarray(mse)) | (gap <= ABS)
            rel = np.where(np.asarray(mse) > ABS, gap / np.maximum(np.asarray(mse), 1e-300), 0.0)
            worst = max(worst, float(rel.max()))
            failed += int((~ok).sum())
            print(f"{table} ({name}) {w}: python {np.array2string(np.asarray(mse), precision=4)} "
                  f"float32 C {np.array2string(np.asarray(r.c.mse[w]), precision=4)} {'ok' if ok.all() else 'OUT'}")
        print(f"{table} ({name}): status python {r.python.status}, C {r.c.status}; largest relative MSE gap "
              f"{worst:.2%}; largest commanded-speed difference {r.max_rpm_cmd_diff:.3g} RPM")
    print("every cell within 10 % or 1e-6 m^2" if failed == 0 else f"{failed} cells outside")


if __name__ == "__main__":
    main()
