"""robust's per-step C (guard, filters, Eq. (27), thrust) on a Cortex-M4F: sizes, instructions
per step, and a replay on qemu against the host.

Exports robust's per-step parts (Table 1's vehicle) in float32, cross-builds the size image
(every function once, ``--gc-sections``) and the replay image, replays ``--seconds`` of
``--scenario`` flown by the Python ``robust`` (Table 6's observation errors, ``--fault``
injected) through ``qm_robust_filters_step`` on qemu's netduinoplus2 and on the host, and
prints flash and static RAM, the largest symbols, the instructions per step (median and max)
and how many steps agree bit for bit. Needs gcc-arm-none-eabi, libnewlib-arm-none-eabi and
qemu-system-arm (docs/design/c-export.md). An instruction count is a lower bound on cycles.

    python benchmarks/export_c_robust_m4.py [--scenario aggressive-disturbed] [--seconds 20]
        [--fault position:garbage@0.3-0.33] [--whole] [--out DIR]

``--whole``: the whole attitude step instead (``qm_robust_update``: the parts above with
flatness of the plan less d, Eq. (43) within the reachable speeds and the motor lead), the
recorded flight's plans handed to it.
"""
import argparse
import tempfile

from quadmpc.export.mcu import SYSCLK_HZ
from quadmpc.export.robust_filters import measure_robust_attitude_mcu, measure_robust_filters_mcu

from export_c_m4 import largest


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--scenario", default="aggressive-disturbed")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--fault", action="append", default=None)
    p.add_argument("--whole", action="store_true")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    out = a.out or tempfile.mkdtemp(prefix="quadmpc-robust-m4-")
    faults = a.fault if a.fault is not None else ["position:garbage@0.3-0.33"]
    measure = measure_robust_attitude_mcu if a.whole else measure_robust_filters_mcu
    m = measure(a.scenario, a.seconds, faults, out=out)
    s = m["step"]
    what = "attitude step (qm_robust_update)" if a.whole else "guard + filters + Eq. (27) + thrust"
    print(f"robust's {what} on a Cortex-M4F (float32, -Os; qemu netduinoplus2), "
          f"{m['scenario']} {m['seconds']:g} s, faults {', '.join(m['faults']) or 'none'} (flight: {m['status']}):")
    print(f"  flash {m['flash']} B, static RAM {m['ram']} B (arm-none-eabi-size of the size image)")
    print(f"  {'qm_robust_update' if a.whole else 'qm_robust_filters_step'}: median {s['median']:.0f}, max {s['max']:.0f} instructions ({s['calls']} steps; "
          f"max {s['max'] / SYSCLK_HZ * 1e6:.1f} us at 168 MHz, one instruction a cycle)")
    print(f"  {m['identical']} of {m['calls']} steps bit for bit equal to the host float32 build; codes {m['codes']}")
    print("largest symbols of the size image:")
    elf = "quadmpc_robust_update_m4_size.elf" if a.whole else "quadmpc_robust_filters_m4_size.elf"
    for size, name, kind in largest(f"{out}/{elf}"):
        print(f"  {size:7d} {kind} {name}")


if __name__ == "__main__":
    main()
