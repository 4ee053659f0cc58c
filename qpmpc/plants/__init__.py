"""Plants and inner loops: the exact unicycle, the Euler-Lagrange robot with its robust inner
torque loop and disturbances, and the PyBullet Husky (optional extra).

May import: :mod:`qpmpc.core`, :mod:`qpmpc.model`.
"""

from .kinematic import KinematicPlant

__all__ = ["KinematicPlant"]
