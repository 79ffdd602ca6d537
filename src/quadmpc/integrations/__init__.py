"""Adapters that fly quadmpc's controllers inside other simulators.

* :mod:`quadmpc.integrations.rotorpy`: RotorPy (``pip install 'quadmpc[rotorpy]'``).
* :mod:`quadmpc.integrations.crazyflie`: full-state setpoints to a Crazyflie through cflib
  (``pip install 'quadmpc[crazyflie]'``).

Each adapter lives in its own module, imported on demand, so importing this package
never needs a simulator.
"""
