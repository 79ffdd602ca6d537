"""quadmpc: the LMPC + robust SO(3) quadrotor controller of Xu et al. (Drones 2023, 7, 557).

Implemented, verified against independent numerics, and reproduced in simulation.
"""
__version__ = "0.1.0"
