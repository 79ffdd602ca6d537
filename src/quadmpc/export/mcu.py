"""An exported controller on the Crazyflie's MCU class: sizes and instructions per call.

:func:`measure_mcu` cross-builds the float32 export for a Cortex-M4F (:func:`.build.build_m4`,
the Crazyflie firmware's flags), reads ``arm-none-eabi-size`` of the size image (every API
function once, ``--gc-sections``), replays the inputs of a quadmpc flight on qemu's
netduinoplus2 (STM32F405) and counts the instructions of every ``qm_plan`` and ``qm_update``.
Under ``qemu -icount shift=0`` the emulated clock advances 1 ns per instruction, so the
SysTick (168 MHz core clock) counts 0.168 ticks per instruction: an instruction count is a
lower bound on the cycles a real M4 takes (flash wait states, the FPU's 14-cycle divisions
and square roots, pipeline refills come on top), not a timing.
"""
from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["SYSCLK_HZ", "MCUToolchainMissing", "have_mcu_toolchain", "measure_mcu", "format_mcu"]

SYSCLK_HZ = 168e6
"""qemu's netduinoplus2 (STM32F405) core clock, which drives the SysTick."""

TOOLS = ("arm-none-eabi-gcc", "arm-none-eabi-size", "qemu-system-arm")


class MCUToolchainMissing(RuntimeError):
    """The ARM cross-compiler or qemu is not installed (the message names which)."""


def have_mcu_toolchain():
    """The names of the missing tools (empty when all of ``TOOLS`` are on PATH)."""
    return [t for t in TOOLS if shutil.which(t) is None]


def _stats(x):
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return {"calls": 0, "median": None, "max": None}
    return {"calls": int(x.size), "median": float(np.median(x)), "max": float(np.max(x))}


def measure_mcu(controller="proposed", scenario="aggressive", seconds=20.0, vehicle=None, seed=3, out=None,
                check_host=True):
    """Sizes and instruction counts of ``controller``'s float32 export on the Cortex-M4F.

    Flies ``scenario`` for ``seconds`` with the Python controller as the scenario builds it (its MPC
    settings: Table 5's ``acrobatic`` plans inverted flight with a jerk box; the scenario's noise, seed
    ``seed``), replays its recorded inputs on qemu and, with ``check_host``, on the host float32
    build. Returns a dict: ``flash``, ``ram`` (bytes), ``plan``, ``plan_qp``, ``plan_shortcut``,
    ``update`` (``calls``, ``median``, ``max`` instructions), ``qp_axes`` (axis QPs solved),
    ``identical`` (calls whose outputs equal the host build's bit for bit, or None) and ``calls``.
    Raises :class:`MCUToolchainMissing` naming a missing tool.
    """
    missing = have_mcu_toolchain()
    if missing:
        raise MCUToolchainMissing(f"needs {', '.join(missing)} (Debian: apt-get install gcc-arm-none-eabi "
                                  "libnewlib-arm-none-eabi qemu-system-arm)")
    from ..scenarios import SCENARIOS, _initial_state, scenario_controller
    from ..sim import SimConfig, simulate
    from ..vehicle import PAPER
    from .build import build_host_replay, build_m4, m4_size, run_qemu
    from .generator import export_c
    from .replay import InputRecorder, parse_replay_output, replay_ticks, write_replay
    vehicle = vehicle or PAPER
    out = Path(out or tempfile.mkdtemp(prefix="quadmpc-mcu-"))
    sc = SCENARIOS[scenario]
    ctrl = scenario_controller(sc, controller, vehicle)
    export_c(ctrl, out, float32=True)
    flash, ram = m4_size(build_m4(out))
    ref = sc.make_reference()
    st = ctrl.mpc.settings
    rec = InputRecorder(scenario_controller(sc, controller, vehicle), st.Ts * np.arange(1, st.N + 1))
    simulate(vehicle, rec, ref, _initial_state(sc, vehicle, ref), SimConfig(t_final=seconds, fast_loop=False),
             noise=sc.noise, seed=seed)
    events = [e for e in rec.events if e[1] < seconds - 1e-9]
    write_replay(events, out)
    text = run_qemu(build_m4(out, replay=True), timeout=max(600.0, 60.0 * seconds))
    ticks = replay_ticks(text)
    if len(ticks) != len(events):
        raise RuntimeError(f"qemu replay printed {len(ticks)} of {len(events)} calls")
    insn = np.array([t for _, t in ticks]) * 1e9 / SYSCLK_HZ
    is_plan = np.array([k == "P" for k, _ in ticks])
    plans = [e for e in events if e[0] == "plan"]
    is_qp = np.array([any(i > 0 for i in e[4].iterations) for e in plans], dtype=bool)
    p_insn = insn[is_plan]
    identical = None
    if check_host:
        on_m4 = parse_replay_output(text)
        exe = build_host_replay(out)
        on_host = parse_replay_output(subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout)
        identical = sum(x == y for x, y in zip(on_m4, on_host)) if len(on_m4) == len(on_host) else 0
    return {"controller": controller, "scenario": scenario, "seconds": float(seconds), "flash": flash, "ram": ram,
            "plan": _stats(p_insn), "plan_qp": _stats(p_insn[is_qp]), "plan_shortcut": _stats(p_insn[~is_qp]),
            "update": _stats(insn[~is_plan]),
            "qp_axes": int(sum(sum(i > 0 for i in e[4].iterations) for e in plans)),
            "identical": identical, "calls": len(events), "out": str(out)}


def format_mcu(m):
    """Plain-text lines of :func:`measure_mcu`'s result."""
    def row(name, s):
        if not s["calls"]:
            return f"  {name:28s} no calls"
        return (f"  {name:28s} median {s['median']:9.0f}  max {s['max']:9.0f} instructions  ({s['calls']} calls; "
                f"max {s['max'] / SYSCLK_HZ * 1e3:.3f} ms at 168 MHz, one instruction a cycle)")
    lines = [f"{m['controller']} on a Cortex-M4F (float32, -Os; qemu netduinoplus2), {m['scenario']} "
             f"{m['seconds']:g} s:",
             f"  flash {m['flash']} B, static RAM {m['ram']} B (arm-none-eabi-size of the size image)",
             row("attitude step (qm_update)", m["update"]), row("plan (qm_plan)", m["plan"]),
             row("  plans with a QP", m["plan_qp"]), row("  plans by the shortcut", m["plan_shortcut"]),
             f"  axis QPs solved: {m['qp_axes']}"]
    if m["identical"] is not None:
        lines.append(f"  {m['identical']} of {m['calls']} calls bit for bit equal to the host float32 build")
    lines.append("  An instruction count is a lower bound on cycles, not a timing (flash wait states, 14-cycle "
                 "divisions and square roots and pipeline refills come on top).")
    return "\n".join(lines)
