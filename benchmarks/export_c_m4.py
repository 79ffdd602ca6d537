"""The C export of ``proposed`` on a Cortex-M4F: sizes, instructions per call, and a replay on
qemu against the host.

Exports ``proposed`` (Table 1's vehicle) in float32, cross-builds the size image (every API
function once, ``--gc-sections``) and the replay image, replays the inputs of ``--seconds`` of
``--scenario`` (Table 6's observation errors where the scenario has them) on qemu's
netduinoplus2 and on the host, and prints the flash and static RAM, the symbols that take the
most of each, the instructions per attitude step and per plan (median and max), and how many
calls agree bit for bit. Needs gcc-arm-none-eabi, libnewlib-arm-none-eabi and qemu-system-arm
(docs/design/c-export.md). An instruction count is a lower bound on cycles, not a timing.

    python benchmarks/export_c_m4.py [--scenario aggressive] [--seconds 20] [--out DIR]
"""
import argparse
import subprocess
import tempfile

from quadmpc.export.mcu import format_mcu, measure_mcu


def largest(elf, n=8):
    out = subprocess.run(["arm-none-eabi-nm", "--size-sort", "-S", "-t", "d", str(elf)], capture_output=True,
                         text=True, check=True).stdout.split("\n")
    rows = [line.split() for line in out if len(line.split()) == 4]
    return [(int(r[1]), r[3], r[2]) for r in rows][-n:][::-1]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--scenario", default="aggressive")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--out", default=None)
    a = p.parse_args()
    out = a.out or tempfile.mkdtemp(prefix="quadmpc-m4-")
    m = measure_mcu("proposed", a.scenario, a.seconds, out=out)
    print(format_mcu(m))
    print("largest symbols of the size image:")
    for size, name, kind in largest(f"{out}/quadmpc_proposed_m4_size.elf"):
        print(f"  {size:7d} {kind} {name}")


if __name__ == "__main__":
    main()
