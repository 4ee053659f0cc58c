"""The model: unicycle kinematics, the robot-frame error and its exact sampled-data map,
references, the stage data of a horizon, the closed-form discretization, LQR ingredients,
saturation to ``U``, the validation of measurements, and the closed-loop metric.

May import: :mod:`qpmpc.core`.
"""
