"""The C export of ``proposed`` on a Cortex-M4F: sizes, and a replay on qemu against the host.

Exports ``proposed`` (Table 1's vehicle) in float32, cross-builds the size image (every API
function once, ``--gc-sections``) and the replay image, replays the inputs of the first
``--seconds`` of Eq. (45) with Table 6's observation errors on qemu's netduinoplus2 and on
the host, and prints the flash and static RAM, the symbols that take the most of each, and
how many calls agree bit for bit. Needs gcc-arm-none-eabi, libnewlib-arm-none-eabi and
qemu-system-arm (docs/design.md "C export").

    python benchmarks/export_c_m4.py [--seconds 0.25] [--out DIR]
"""
import argparse
import subprocess
import tempfile
import time

import numpy as np

from quadmpc.control.registry import make_controller
from quadmpc.export import export_c
from quadmpc.export.build import build_host_replay, build_m4, m4_size, run_qemu
from quadmpc.export.replay import InputRecorder, parse_replay_output, replay_ticks, write_replay

SYSCLK_HZ = 168e6
"""qemu's netduinoplus2 (STM32F405) core clock, which drives the SysTick; under -icount shift=0
the emulated time is 1 ns per instruction, so instructions = ticks * 1e9 / SYSCLK_HZ."""
from quadmpc.scenarios import SCENARIOS, _initial_state
from quadmpc.sim import SimConfig, simulate
from quadmpc.vehicle import PAPER


def largest(elf, n=8):
    out = subprocess.run(["arm-none-eabi-nm", "--size-sort", "-S", "-t", "d", str(elf)], capture_output=True,
                         text=True, check=True).stdout.split("\n")
    rows = [line.split() for line in out if len(line.split()) == 4]
    return [(int(r[1]), r[3], r[2]) for r in rows][-n:][::-1]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=float, default=0.25)
    p.add_argument("--out", default=None)
    a = p.parse_args()
    out = a.out or tempfile.mkdtemp(prefix="quadmpc-m4-")
    ctrl = make_controller("proposed", PAPER)
    export_c(ctrl, out, float32=True)
    flash, ram = m4_size(build_m4(out))
    print(f"proposed, float32, Cortex-M4F -Os: flash {flash} B, static RAM {ram} B")
    for size, name, kind in largest(f"{out}/quadmpc_proposed_m4_size.elf"):
        print(f"  {size:7d} {kind} {name}")
    sc = SCENARIOS["aggressive-disturbed"]
    ref = sc.make_reference()
    rec = InputRecorder(make_controller("proposed", PAPER), ctrl.mpc.settings.Ts * np.arange(1, ctrl.mpc.settings.N + 1))
    simulate(PAPER, rec, ref, _initial_state(sc, PAPER, ref), SimConfig(t_final=a.seconds, fast_loop=False),
             noise=sc.noise, seed=3)
    events = [e for e in rec.events if e[1] < a.seconds - 1e-9]
    qp = sum(e[0] == "plan" and any(i > 0 for i in e[4].iterations) for e in events)
    write_replay(events, out)
    t0 = time.perf_counter()
    text = run_qemu(build_m4(out, replay=True))
    on_m4 = parse_replay_output(text)
    t1 = time.perf_counter()
    ticks = replay_ticks(text)
    insn = np.array([t for _, t in ticks]) * 1e9 / SYSCLK_HZ
    kinds = [k for k, _ in ticks]
    plans = [e for e in events if e[0] == "plan"]
    is_qp = np.array([any(i > 0 for i in e[4].iterations) for e in plans])
    p_insn = insn[[k == "P" for k in kinds]]
    u_insn = insn[[k == "U" for k in kinds]]
    for name, x in (("qm_plan with a DAQP solve", p_insn[is_qp]), ("qm_plan, shortcut only", p_insn[~is_qp]),
                    ("qm_update", u_insn)):
        if len(x):
            print(f"{name}: instructions median {np.median(x):.0f}, max {np.max(x):.0f} "
                  f"({np.max(x) / SYSCLK_HZ * 1e3:.3f} ms at 168 MHz and one instruction a cycle)")
    exe = build_host_replay(out)
    on_host = parse_replay_output(subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout)
    same = sum(x == y for x, y in zip(on_m4, on_host))
    print(f"replay of {len(events)} calls ({sum(e[0] == 'plan' for e in events)} plans, {qp} with a DAQP solve): "
          f"{same} of {len(on_host)} identical bit for bit on qemu and the host (qemu {t1 - t0:.2f} s)")


if __name__ == "__main__":
    main()
