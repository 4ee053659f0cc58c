"""The generated C's default iteration cap: OSQP iterations per QP solve after which the step
takes the fallback (``PREFIX_set_max_iter`` changes it at run time).

Derived from the measured distribution (docs/codegen.md, "Bounded time"), 2026-12-20, the
figure8 grid build (N 20, dt 0.1, default terminal):

* nominal closed loops of the Python controller, which takes the C step's iterations exactly
  (figure8, circle, S-curve, a random CSV, a sweep of the whole input box, figure8 from 1 m off
  and backwards, the circle from a 2 rad heading error; 3950 steps with each linearization):
  every solve that OSQP ends by its termination test takes at most 84 iterations (two steps of
  the sweep; then 60, figure8 backwards), and one step of the sweep takes 204: stopped at 96 it
  ends "solved inaccurate" and is accepted (no fallback; that run's closed-loop cost changes by
  -3e-6 relative, every other run's not at all);
* 2 * 10^4 faulted firmware steps (a fault every 50 steps, cap 400): the solves that converge
  take at most 114 iterations (26 of them above 96), 80 (the teleports) run to 400;
* the cost of a step on the Cortex-M7: about 47.5 k instructions per ADMM iteration over a p50
  step of 1.26 M, so a worst step within 4x the p50 allows at most ~99 iterations.

The cap is the largest multiple of the adaptive-rho interval (24 = 4 x ``check_termination``)
within that bound, 96: above every converging nominal solve but the one outlier, at the price
of a fallback (the shifted plan) for the ~0.15 % of faulted-run steps that would have
converged between 97 and 114 iterations (147 of 10^5; the worst step is then 3.86x the p50,
docs/codegen.md). Python's :class:`~qpmpc.core.config.SolverSettings` keeps its own
``max_iter`` (400, no real-time bound to keep): a build made with an explicit ``max_iter``
(``generate``'s argument, ``qpmpc codegen --max-iter``) uses that instead, and a Python
controller that must match a build iteration for iteration is given the build's cap
(``SolverSettings(max_iter=manifest["max_iter"])``).
"""

from __future__ import annotations

from ..core.validation import integer
from .errors import CodegenError

#: OSQP iterations per QP solve in the generated C unless the build says otherwise.
EMBEDDED_MAX_ITER = 96


def resolve_max_iter(config_max_iter: int, max_iter: int | None) -> int:
    """The build's cap: ``max_iter`` when given (an integer >= 1), else the smaller of the
    configuration's ``solver.max_iter`` and :data:`EMBEDDED_MAX_ITER`."""
    if max_iter is None:
        return min(int(config_max_iter), EMBEDDED_MAX_ITER)
    return integer("max_iter", max_iter, minimum=1, error=CodegenError)
