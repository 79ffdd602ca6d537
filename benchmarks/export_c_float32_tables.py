"""The float32 C export of ``proposed`` over the paper's Tables 3, 4, 5 and 7 (each table's
controller as its scenario builds it: Table 5's plans inverted flight with a jerk box).

For each table's scenario, flies the float32 export in quadmpc's loop (``quadmpc sil
SCENARIO --float32``) beside the Python controller (the double-precision law; the double
build equals it to round-off, tests/test_export_c.py) and checks every MSE cell: within 10 %
of the Python controller's, or within 1e-6 m^2 where the cell is below that. A table whose
controller the export does not transcribe is reported with the reason. With ``--double`` the
double build flies each table too, and the float32 build's cells are checked against its cells
(the requirement's reference) as well as against the Python controller's.

    python benchmarks/export_c_float32_tables.py [--seed 0] [--tables 5 ...] [--double]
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
    p.add_argument("--tables", nargs="*", default=None, help="table numbers to fly (default all: 3 4 5 7)")
    p.add_argument("--double", action="store_true", help="fly the double build beside the float32 one")
    a = p.parse_args()
    failed = 0
    for table, name in TABLES.items():
        if a.tables and table.split()[-1] not in a.tables:
            continue
        try:
            r = software_in_the_loop(SCENARIOS[name], "proposed", float32=True, seed=a.seed,
                                     build_dir=tempfile.mkdtemp(prefix="quadmpc-f32-"))
        except ExportError as e:
            print(f"{table} ({name}): not exported: {e}")
            continue
        refs = {"python": r.python}
        if a.double:
            r64 = software_in_the_loop(SCENARIOS[name], "proposed", float32=False, seed=a.seed,
                                       build_dir=tempfile.mkdtemp(prefix="quadmpc-f64-"))
            refs["double C"] = r64.c
            print(f"{table} ({name}): double C build: status {r64.c.status}, largest commanded-speed difference "
                  f"from python {r64.max_rpm_cmd_diff:.3g} RPM")
        for against, ref in refs.items():
            worst = 0.0
            for w, mse in ref.mse.items():
                if mse is None:
                    continue
                gap = np.abs(np.asarray(r.c.mse[w]) - np.asarray(mse))
                ok = (gap <= REL * np.asarray(mse)) | (gap <= ABS)
                rel = np.where(np.asarray(mse) > ABS, gap / np.maximum(np.asarray(mse), 1e-300), 0.0)
                worst = max(worst, float(rel.max()))
                failed += int((~ok).sum())
                print(f"{table} ({name}) {w}: {against} {np.array2string(np.asarray(mse), precision=4)} "
                      f"float32 C {np.array2string(np.asarray(r.c.mse[w]), precision=4)} relative gap "
                      f"{np.array2string(rel, formatter={'float_kind': lambda x: f'{x:.2e}'})} {'ok' if ok.all() else 'OUT'}")
            print(f"{table} ({name}) against {against}: status {ref.status}, float32 C {r.c.status}; largest "
                  f"relative MSE gap {worst:.2%}")
        print(f"{table} ({name}): largest commanded-speed difference float32 C - python {r.max_rpm_cmd_diff:.3g} RPM")
    print("every cell within 10 % or 1e-6 m^2" if failed == 0 else f"{failed} cells outside")


if __name__ == "__main__":
    main()
