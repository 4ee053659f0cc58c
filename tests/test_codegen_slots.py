"""The generated C step with terminal slot rows (:mod:`qpmpc.mpc.terminal_slots`) equals the
Python controller where the cutting planes run: the circle with the set imposed and kicks that
push the terminal state against it (tests/test_terminal_slots.py), fed the same poses; commands
within 1e-6, the same iterations, cut rounds and exhausted flags, and at least one cut round.
Both twist modes, both linearizations (one build each: ~5 s)."""

import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from qpmpc import SolverSettings, TrackingMPC
from qpmpc.codegen import build, generate, load

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_terminal_slots import KICKS, REF, _config, _run  # noqa: E402

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")


@pytest.mark.parametrize(
    "twists, lin, scaling",
    [("reference", "reference", 0), ("grid", "previous", 0), ("reference", "reference", 10)],
    ids=["reference", "grid-rti", "reference-scaled"],
)
def test_c_cut_rounds_equal_python(tmp_path, twists, lin, scaling):
    """With the C step's iteration cap (96) the kicks also exhaust it in some cut rounds: the
    flag and the reported violation agree too. ``scaling=10``: a scaled build (the warm start
    of a cut round goes through the scratch that the scaled data also uses)."""
    cfg = _config(terminal_twists=twists, linearization=lin, solver=SolverSettings(scaling=scaling))
    mpc = TrackingMPC(cfg, REF, prepare_terminal=False)
    project = generate(mpc, tmp_path / "p", prefix="smpc", duration=5.0)
    build(project)
    rows = project.manifest["terminal_rows"]
    assert rows == 4
    py = TrackingMPC(cfg, REF, prepare_terminal=False, terminal_rows=rows)
    py.set_max_iter(project.manifest["max_iter"])  # the C step's cap per solve
    gen = load(project, cfg, REF)
    rounds = exhausted = 0
    for kick in KICKS:
        py.reset()
        a, poses, _ = _run(py, kick)
        gen.reset()
        b, _, _ = _run(gen, kick, poses=poses)
        np.testing.assert_allclose([r.u for r in b], [r.u for r in a], rtol=0, atol=1e-6)
        for x, y in zip(a, b, strict=True):
            assert (x.iterations, x.fallback) == (y.iterations, y.fallback)
            assert (x.terminal_cut_rounds, x.terminal_cuts_exhausted) == (
                y.terminal_cut_rounds,
                y.terminal_cuts_exhausted,
            )
            assert y.slack_max == pytest.approx(x.slack_max, abs=1e-9)
        rounds += sum(r.terminal_cut_rounds for r in a)
        exhausted += sum(r.terminal_cuts_exhausted for r in a)
    assert rounds >= 1, exhausted
