"""The MPC: the solver-independent QP layout and its OSQP adapter, the linearizations
(around the reference, RTI around the previous plan), the plan, the fallback chain, and the
controllers (:class:`~qpmpc.TrackingMPC`, :class:`~qpmpc.NonlinearMPC`, the explicit laws).

A step flows one way: pose -> error -> reference window -> stage data -> linearization -> QP
data -> solve -> gate -> command. May import: :mod:`qpmpc.core`, :mod:`qpmpc.model`,
:mod:`qpmpc.terminal`.
"""
