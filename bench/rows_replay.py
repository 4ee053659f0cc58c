"""What the certified set's rows cost the ADMM iterations (issue 17, the C step against OSQP's
plain generated solver): along a closed loop of the controller (reference linearization, the
default certified set), every warm-started QP is solved again by a fresh OSQP on the same data
from the same warm start, (a) as it is, (b) without the terminal rows, (c) with the imposed
terminal rows replaced by ``chol(sum_i a_i a_i')`` rows with far bounds (the same ADMM metric
while no row binds). Prints the mean and largest OSQP iterations of each, and of the
controller's own solves; and the terminal-cost block of the QP for ``--terminal`` ``default``
and ``lqr-cost``. Same OSQP settings as the controller, its termination test every
``check_termination`` iterations (no early test: the matrices change at every step on figure8).

    python bench/rows_replay.py [--scenario figure8] [--steps 600]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import osqp
import scipy.sparse as sp

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.case_instructions import _config  # noqa: E402

FAR = 1e20  # bounds no iterate reaches (finite: OSQP gives such a row the inequality rho)


def _controller(scenario: str, terminal: str):
    from qpmpc import TrackingMPC

    sc, cfg = _config(scenario, terminal)
    cfg = cfg.replace(linearization="reference")
    return sc, cfg, TrackingMPC(cfg, sc.reference())


def _metric_rows(A: sp.csr_matrix, rows: np.ndarray) -> np.ndarray:
    """Rows ``G`` with ``G' G = sum_i a_i a_i'`` over ``rows`` of ``A`` (on their columns)."""
    dense = A[rows].toarray()
    M = dense.T @ dense
    cols = np.nonzero(np.abs(M).sum(axis=0) > 0)[0]
    G = np.zeros((len(cols), A.shape[1]))
    G[:, cols] = np.linalg.cholesky(M[np.ix_(cols, cols)]).T
    return G


def replay(scenario: str, steps: int) -> dict:
    """Iterations per warm-started solve: ``{"controller", "as_is", "no_rows", "metric_rows"}``
    (lists) and the largest difference of (c)'s solution from the controller's."""
    from qpmpc.model.models import unicycle_step

    sc, cfg, ctl = _controller(scenario, "default")
    qp, lay = ctl.qp, ctl.qp.layout
    kw = {**cfg.solver.osqp_kwargs(), "max_iter": 400}
    out: dict = {"controller": [], "as_is": [], "no_rows": [], "metric_rows": [], "dx": 0.0}
    solve = qp.solve

    def run(P, q, A, lo, hi, x0, y0) -> osqp.OSQP:
        s = osqp.OSQP()
        s.setup(P=P, q=q, A=sp.csc_matrix(A), l=lo, u=hi, **kw)
        s.warm_start(x=x0, y=y0)
        return s.solve(raise_error=False)

    def hooked():
        warm = qp._warm_pending
        x0, y0 = qp._warm_x.copy(), qp._warm_y.copy()
        P, q, A, lo, hi = qp.matrices()  # the data this solve pushes
        lo, hi = np.maximum(lo, -1e30), np.minimum(hi, 1e30)
        sol = solve()
        out["controller"].append(sol.iterations)
        if not warm:
            return sol
        A = A.tocsr()
        term = np.arange(lay.ir_term, lay.ir_term + lay.m)
        imposed = term[hi[term] < 1e29]
        keep = np.setdiff1d(np.arange(A.shape[0]), term)
        out["as_is"].append(run(P, q, A, lo, hi, x0, y0).info.iter)
        r = run(P, q, A[keep], lo[keep], hi[keep], x0, y0[keep])
        out["no_rows"].append(r.info.iter)
        if len(imposed):
            G = _metric_rows(A, imposed)
            g = len(G)
            r = run(
                P, q, sp.vstack([A[keep], sp.csr_matrix(G)]), np.r_[lo[keep], -FAR * np.ones(g)],
                np.r_[hi[keep], FAR * np.ones(g)], x0, np.r_[y0[keep], np.zeros(g)],
            )  # fmt: skip
            out["dx"] = max(out["dx"], float(np.max(np.abs(r.x - sol.x))))
        out["metric_rows"].append(r.info.iter)
        return sol

    qp.solve = hooked
    q = np.array(sc.pose0, float)
    for k in range(steps):
        q = unicycle_step(q, ctl.step(q, k * cfg.dt).u, cfg.dt)
    return out


def terminal_cost_block(scenario: str, terminal: str) -> np.ndarray:
    """The QP's Hessian block of p_N (upper triangle) after 50 steps."""
    from qpmpc.model.models import unicycle_step

    sc, cfg, ctl = _controller(scenario, terminal)
    q = np.array(sc.pose0, float)
    for k in range(50):
        q = unicycle_step(q, ctl.step(q, k * cfg.dt).u, cfg.dt)
    N = cfg.horizon
    return ctl.qp.matrices()[0].toarray()[3 * N : 3 * N + 3, 3 * N : 3 * N + 3]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="figure8")
    ap.add_argument("--steps", type=int, default=600)
    a = ap.parse_args()
    res = replay(a.scenario, a.steps)
    for k in ("controller", "as_is", "no_rows", "metric_rows"):
        v = np.asarray(res[k])
        print(f"  {k:>12}: {len(v)} solves, iterations mean {v.mean():.2f}, max {v.max()}")
    print(f"  metric rows: largest |x - x_controller| {res['dx']:.1e}")
    for t in ("default", "lqr-cost"):
        print(f"  terminal {t}: Hessian block of p_N\n{terminal_cost_block(a.scenario, t)}")


if __name__ == "__main__":
    main()
