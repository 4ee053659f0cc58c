"""QP backends: one recorded QP sequence through every solver qpsolvers finds, against our
in-place OSQP path.

The QPs are those ``mpc-default`` solved in a closed-loop run (``TrackingQP.matrices()`` after
each step: OSQP form ``min 0.5 z'Pz + q'z, l <= Az <= u``). Each is handed to ``qpsolvers.solve_qp``
as ``G z <= h`` (finite upper and lower bounds) and ``A_eq z = b`` (rows with ``l == u``), cold,
with each solver's defaults; its time includes qpsolvers' conversion, as a user calling it would
pay. Our path's time is the in-place update plus the warm-started solve of the same run
(``qp_update + solve`` stages). The objective each solver reaches is compared with the best one
on the same QP, and its worst constraint violation is kept.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
import warnings

import numpy as np
import scipy.sparse as sp

from qpmpc import MPCConfig, TrackingMPC
from qpmpc.model.models import unicycle_step

from .case_controllers import scenario_setup
from .stats import summary

_ns = time.perf_counter_ns
_BIG = 1e19


def record(scenario: str, horizon: int, steps: int, warmup: int) -> tuple[list, np.ndarray, list]:
    """Closed-loop run of ``mpc-default``: the QPs after the warm-up, our time per QP [µs] and
    our solutions (``None`` where the step fell back)."""
    cfg_kw, reference, pose0 = scenario_setup(scenario, horizon)
    cfg = MPCConfig(**cfg_kw)
    ctl = TrackingMPC(cfg.replace(linearization="reference"), reference)
    pose = np.array(pose0, dtype=float)
    qps, ours, sols = [], [], []
    for k in range(steps + warmup):
        res = ctl.step(pose, k * cfg.dt)
        if k >= warmup:
            qps.append(ctl.qp.matrices())
            ours.append(res.timings_us["qp_update"] + res.timings_us["solve"])
            sol = ctl.qp.solver._solver.solution.x  # what OSQP holds after this step's solve
            sols.append(None if res.fallback else np.array(sol))
        pose = unicycle_step(pose, res.u, cfg.dt)
    return qps, np.array(ours), sols


def to_qpsolvers(P, q, A, lo, hi) -> dict:
    """OSQP form to qpsolvers' ``P, q, G, h, A, b`` (full symmetric ``P``)."""
    P_full = (P + sp.triu(P, k=1).T).tocsc()
    eq = lo == hi
    up = ~eq & (hi < _BIG)
    dn = ~eq & (lo > -_BIG)
    A = A.tocsr()
    G = sp.vstack([A[up], -A[dn]]).tocsc()
    h = np.concatenate([hi[up], -lo[dn]])
    return {"P": P_full, "q": q, "G": G, "h": h, "A": A[eq].tocsc(), "b": lo[eq]}


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level prints on stdout (a solver banner) for the duration."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _objective(P, q, z) -> float:
    return float(0.5 * z @ (P @ z) + q @ z) if z is not None else float("nan")


def _violation(A, lo, hi, z) -> float:
    if z is None:
        return float("inf")
    Az = A @ z
    return float(np.max(np.maximum(np.maximum(lo - Az, Az - hi), 0.0)))


def run(scenario: str, horizon: int, n_qps: int, warmup: int, log=print) -> dict:
    """Per solver: time summary, objective gap to the best solver, violation, failures."""
    import qpsolvers

    qps, ours, sols = record(scenario, horizon, n_qps, warmup)
    solvers = sorted(qpsolvers.available_solvers)
    mine = "qpmpc-osqp-inplace"
    log(
        f"  {len(qps)} QPs ({qps[0][2].shape[1]} variables, {qps[0][2].shape[0]} rows) "
        f"through {', '.join(solvers)}"
    )
    conv = [to_qpsolvers(*qp) for qp in qps]
    dense = [{k: (v.toarray() if sp.issparse(v) else v) for k, v in c.items()} for c in conv]
    obj = {s: np.full(len(qps), np.nan) for s in solvers}
    viol = {s: np.full(len(qps), np.nan) for s in solvers}
    times = {s: np.full(len(qps), np.nan) for s in solvers}
    fails = dict.fromkeys(solvers, 0)
    with warnings.catch_warnings(), _quiet_stdout():
        warnings.simplefilter("ignore")
        for i, qp in enumerate(qps):
            for s in solvers:  # solvers take turns on each QP
                c = conv[i] if s in qpsolvers.sparse_solvers else dense[i]
                try:
                    t0 = _ns()
                    z = qpsolvers.solve_qp(**c, solver=s)
                    times[s][i] = (_ns() - t0) * 1e-3
                except Exception:
                    z = None
                if z is None:
                    fails[s] += 1
                    continue
                obj[s][i] = _objective(qp[0], qp[1], z)
                viol[s][i] = _violation(qp[2], qp[3], qp[4], z)
    obj[mine] = np.array([_objective(qp[0], qp[1], z) for qp, z in zip(qps, sols, strict=True)])
    viol[mine] = np.array([_violation(*qp[2:], z) for qp, z in zip(qps, sols, strict=True)])
    times[mine] = ours
    fails[mine] = sum(z is None for z in sols)
    solvers = [mine, *solvers]
    # Reference objective: an interior-point solve (clarabel) when there is one, else the lowest.
    ref = "clarabel" if "clarabel" in solvers else None
    best = obj[ref] if ref else np.nanmin(np.vstack([obj[s] for s in solvers]), axis=0)
    rows = {}
    for s in solvers:
        gap = obj[s] - best
        ok = np.isfinite(gap)
        rel = gap[ok] / np.maximum(np.abs(best[ok]), 1e-9)
        rows[s] = {
            **summary(times[s]),
            "objective_gap_abs_p50": float(np.median(np.abs(gap[ok]))) if ok.any() else None,
            "objective_gap_abs_max": float(np.max(np.abs(gap[ok]))) if ok.any() else None,
            "objective_gap_rel_p50": float(np.median(np.abs(rel))) if ok.any() else None,
            "violation_max": float(np.nanmax(viol[s])) if np.any(np.isfinite(viol[s])) else None,
            "failures": fails[s],
        }
    rows[mine]["note"] = "qp_update + solve stages of TrackingMPC (warm-started, in place)"
    return {
        "reference_solver": ref or "lowest objective",
        "scenario": scenario,
        "horizon": horizon,
        "qps": len(qps),
        "variables": int(qps[0][2].shape[1]),
        "rows": int(qps[0][2].shape[0]),
        "solvers": rows,
    }
