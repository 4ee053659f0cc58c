"""Test helpers: a reference made of the sample rows a C harness or the firmware read, and the
Python controller replayed at the poses and times a C run logged."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qpmpc import Reference, TrackingMPC


@dataclass(frozen=True, eq=False)
class RowsReference(Reference):
    """``rows (K, 5)`` sampled at ``t = i dt``; at a sample time the row itself (the C side's
    window of step k is rows k..k+N, while a reference samples ``t_k + i dt``, which can round
    differently and, at a terminal-cell boundary, pick another cell)."""

    rows: np.ndarray
    dt: float
    name: str = "rows"

    def at(self, t):
        i = np.rint(np.asarray(t, float) / self.dt).astype(int)
        return self.rows[np.clip(i, 0, len(self.rows) - 1)]


def replay(cfg, rows: np.ndarray, t, poses, commands, iterations, atol: float, **mpc_kw) -> float:
    """Step a fresh Python controller at the logged ``poses (K, 3)`` and times ``t (K,)`` on the
    rows the C side read; assert the same OSQP iterations and ``commands (K, 2)`` within
    ``atol``; returns the largest difference."""
    ref = RowsReference(np.asarray(rows, float), cfg.dt)
    rows_qp = mpc_kw.pop("terminal_rows", None)  # a TrackingMPC keyword; the rest config fields
    budget = mpc_kw.pop("step_budget", None)  # TrackingMPC.set_step_iteration_budget
    py = TrackingMPC(cfg.with_options(mpc_kw), ref, prepare_terminal=False, terminal_rows=rows_qp)
    py.set_step_iteration_budget(budget)
    worst = 0.0
    for k in range(len(t)):
        res = py.step(poses[k], float(t[k]))
        assert res.iterations == iterations[k], (k, res.iterations, iterations[k])
        worst = max(worst, float(np.max(np.abs(res.u - commands[k]))))
        np.testing.assert_allclose(commands[k], res.u, rtol=0, atol=atol, err_msg=f"step {k}")
    return worst
