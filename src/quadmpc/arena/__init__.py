"""``quadmpc arena``: the registered controllers against each other on the experiments the
field uses (wind, parameter errors, external force and torque, rotor loss, sensing delay,
noise, aerodynamics), with "when does it fail" and delay-margin searches.

:mod:`.cells` defines the experiments and flies one trial of a cell; :mod:`.run` plans the
matrix, flies it through the campaign engine (resumable) and searches the failure
intensities; :mod:`.report` writes arena.md. docs/design/arena.md has the definitions and
docs/guide/arena.md the use.
"""
from .cells import EXPERIMENTS, TRAJECTORIES, VEHICLES, Cell, cell_scenario, fly_cell
from .run import bisect_threshold, plan_matrix, run_arena, summarize_rows

__all__ = ["EXPERIMENTS", "TRAJECTORIES", "VEHICLES", "Cell", "cell_scenario", "fly_cell", "bisect_threshold",
           "plan_matrix", "run_arena", "summarize_rows"]
