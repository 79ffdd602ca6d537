"""Adapters that fly quadmpc's controllers inside other simulators.

* :mod:`quadmpc.integrations.rotorpy`: RotorPy (``pip install 'quadmpc[rotorpy]'``).

Each adapter lives in its own module, imported on demand, so importing this package
never needs a simulator.
"""
