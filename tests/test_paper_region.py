"""The paper's terminal region (eq. 13) and law (eq. 14), checked against independent numbers.

Paper case 1: v_r = 0.015 m/s, w_r = 0; case 2: w_r = 0.04 rad/s. v_max 0.5, w_max 1, dt 0.1,
Q = diag(0.5, 0.5, 0.5), P = diag(0.2, 0.2), k1 = 2, k2 = 1 (the issue's numbers).
"""

import numpy as np
import pytest

from qpmpc import ConfigError, MPCConfig, TrackingMPC
from qpmpc.model.models import error_rhs, error_step
from qpmpc.model.references import ConstantTwist
from qpmpc.terminal.choose import make_terminal_provider
from qpmpc.terminal.paper_region import (
    PIECES,
    check_paper_gains,
    corrected_law,
    omega_contains,
    piece_polyhedron,
    printed_law,
    sample_omega,
)
from qpmpc.terminal.providers import PaperRegionProvider
from qpmpc.terminal.verify import verify_terminal

VMAX, WMAX, DT, K1, K2 = 0.5, 1.0, 0.1, 2.0, 1.0
Q = np.diag([0.5, 0.5, 0.5])
P = np.diag([0.2, 0.2])
CASES = [(0.015, 0.0), (0.015, 0.04)]


def _in_omega_by_hand(p, v_r, w_r, printed):
    """Eq. 13 written out again, independently of qpmpc.terminal.paper_region."""
    xe, ye, th = p.T
    c = v_r * np.cos(th)
    lo, hi = ((c - VMAX) / K1, (c + VMAX) / K1) if printed else (-c / K1, (VMAX - c) / K1)
    return (
        (abs(xe) >= abs(ye))
        & (ye * th < 0)
        & (lo <= xe)
        & (xe <= hi)
        & (-(WMAX + w_r) / K2 <= th)
        & (th <= (WMAX - w_r) / K2)
    )


def _uniform_in_omega(n, v_r, w_r, printed, seed):
    rng = np.random.default_rng(seed)
    box = np.array([0.3, 0.3, 1.1])
    out = []
    while sum(map(len, out)) < n:
        p = rng.uniform(-box, box, size=(20_000, 3))
        out.append(p[_in_omega_by_hand(p, v_r, w_r, printed)])
    return np.vstack(out)[:n]


def _stage(p, ue):
    return np.einsum("ni,ij,nj->n", p, Q, p) + np.einsum("ni,ij,nj->n", ue, P, ue)


def test_printed_eq14_violates_the_decrease_and_corrected_law_gives_eq15():
    v_r, w_r = CASES[0]
    p = np.array([[0.2573, -0.2198, 0.0605]])
    assert _in_omega_by_hand(p, v_r, w_r, printed=True)[0]  # inside the printed region
    # dg/dt = p . p_dot with the exact error dynamics (eq. 7); u_e from eq. 8.
    u = printed_law(p, v_r, w_r, K1, K2)
    ue = np.stack([v_r * np.cos(p[:, 2]) - u[:, 0], w_r - u[:, 1]], axis=-1)
    val = float((p * error_rhs(p, u, v_r, w_r)).sum() + _stage(p, ue)[0])
    assert val == pytest.approx(0.241, abs=5e-4) and val > 0
    # Corrected law: dg/dt = -k1 xe^2 - k2 the^2 + v_r ye sin(the), everywhere (random points).
    rng = np.random.default_rng(3)
    for v_r, w_r in CASES + [(0.3, 0.3)]:
        x = rng.uniform(-1, 1, size=(1000, 3))
        gdot = (x * error_rhs(x, corrected_law(x, v_r, w_r, K1, K2), v_r, w_r)).sum(-1)
        xe, ye, th = x.T
        np.testing.assert_allclose(
            gdot, -K1 * xe**2 - K2 * th**2 + v_r * ye * np.sin(th), atol=1e-12
        )


@pytest.mark.parametrize("v_r,w_r", CASES)
def test_printed_xe_bounds_violate_U_for_about_half_the_samples(v_r, w_r):
    for printed, lo, hi in ((True, 0.4, 0.6), (False, 0.0, 0.0)):
        X = _uniform_in_omega(20_000, v_r, w_r, printed, seed=1)
        u = corrected_law(X, v_r, w_r, K1, K2)
        bad = (u[:, 0] < 0) | (u[:, 0] > VMAX + 1e-12) | (abs(u[:, 1]) > WMAX + 1e-12)
        # Printed bounds: v = 2 v_r cos(the) + k1 xe - ... spans [2 v_r c - v_max, 2 v_r c + v_max],
        # so v < 0 on (v_max - 2 v_r)/(2 v_max) = 47 % of the xe range plus v > v_max on 3 %.
        assert lo <= bad.mean() <= hi, bad.mean()
    # The library's sampler agrees with the hand-written membership.
    Y = sample_omega(5000, v_r, w_r, VMAX, WMAX, K1, K2, np.random.default_rng(2))
    assert _in_omega_by_hand(Y, v_r, w_r, printed=False).all()
    assert omega_contains(X, v_r, w_r, VMAX, WMAX, K1, K2).all()


@pytest.mark.parametrize("v_r,w_r", CASES)
def test_omega_is_not_invariant(v_r, w_r):
    """Continuous-time law (1 ms steps of the exact map): ~25 % leave within 0.1 s, all by 10 s."""
    X = _uniform_in_omega(4000, v_r, w_r, printed=False, seed=5)
    p, left, h = X.copy(), np.zeros(len(X), bool), 1e-3
    for k in range(int(round(10.0 / h))):
        p = error_step(p, corrected_law(p, v_r, w_r, K1, K2), v_r, w_r, h)
        left |= ~_in_omega_by_hand(p, v_r, w_r, printed=False)
        if k + 1 == 100:
            early = left.mean()
            assert 0.15 < early < 0.35, early
        if left.all():
            break
    assert left.all() and (k + 1) * h <= 10.0
    # The verifier (sampled-data law held over dt) says the same and refuses to certify.
    rep = verify_terminal("paper", v_r, w_r, VMAX, WMAX, DT, samples=4000)
    assert not rep.certified
    assert 0.15 < rep.one_step["left_set"] / rep.samples < 0.4
    assert rep.left_set == rep.samples  # every sampled point leaves within 10 s
    assert rep.input_violations == 0  # corrected bounds: u in U everywhere in Omega


def test_pieces_are_inner_polyhedra_of_omega():
    rng = np.random.default_rng(7)
    for v_r, w_r in CASES + [(0.3, 0.3), (0.2, -0.6)]:
        for pc in PIECES:
            H, h = piece_polyhedron(pc, v_r, w_r, VMAX, WMAX, K1, K2)
            assert H.shape == (5, 3) and np.allclose(np.linalg.norm(H, axis=1), 1.0)
            assert np.all(h >= 0)  # the origin is in the closed piece
            # Sample a box around the piece, keep the piece's interior: all of it is in Omega.
            xm = (VMAX - v_r) / K1 if pc[0] > 0 else v_r / K1
            lo = np.array([min(0, pc[0] * xm), -xm, min(0, pc[1] * np.pi / 2)])
            hi = np.array([max(0, pc[0] * xm), xm, max(0, pc[1] * np.pi / 2)])
            x = rng.uniform(lo, hi, size=(50_000, 3))
            x = x[(x @ H.T < h - 1e-12).all(axis=1)]
            assert len(x) > 1000
            assert _in_omega_by_hand(x, v_r, w_r, printed=False).all()
            assert np.all(np.sign(x[:, 0]) == pc[0]) and np.all(np.sign(x[:, 2]) == pc[1])


def test_gain_conditions_are_checked():
    check_paper_gains(Q, P, K1, K2)  # the paper's gains pass: 0.7 > 0.5, 0.3 > 0
    with pytest.raises(ConfigError, match="k1 - q1 - p1 k1\\^2 > q2"):
        check_paper_gains(Q, P, 1.0, K2)  # 1 - 0.5 - 0.2 = 0.3 is not > 0.5
    with pytest.raises(ConfigError, match="k2 - q3 - p2 k2\\^2 > 0"):
        check_paper_gains(Q, P, K1, 5.0)  # 5 - 0.5 - 0.2*25 < 0
    cfg = MPCConfig.from_terminal("paper", k1=1.0)
    with pytest.raises(ConfigError, match="gain condition"):
        TrackingMPC(cfg, ConstantTwist(0.3, 0.3))
    with pytest.raises(ConfigError, match="gain condition"):
        verify_terminal("paper", 0.015, 0.0, k2=5.0)


def test_paper_provider_rows_and_piece_hysteresis():
    cfg = MPCConfig.from_terminal("paper")
    prov = make_terminal_provider(cfg)
    assert isinstance(prov, PaperRegionProvider) and prov.n_rows == 5
    ing = prov.ingredients(0.3, 0.3, None)
    assert ing.H.shape == (5, 3) and not ing.certified and ing.source == (1, 1)
    np.testing.assert_allclose(ing.P_f, 0.5 * np.eye(3))
    # A hint barely on the other side of the xe = 0 face does not switch; a clear one does.
    x_ext = 0.3 / K1  # extent of the xe < 0 pieces for v_r = 0.3
    small = np.array([-0.01 * x_ext, -0.001, 0.0])
    assert prov.ingredients(0.3, 0.3, small).source == (1, 1)
    assert prov.ingredients(0.3, 0.3, np.array([-0.5 * x_ext, 0.0, 0.2])).source == (-1, 1)
    assert prov.ingredients(0.3, 0.3, np.array([-0.5 * x_ext, 0.0, -0.3])).source == (-1, -1)
    assert prov.switches == 2
    prov.reset()
    assert prov.piece == (1, 1) and prov.switches == 0
