"""Shared fixtures: the three references the NMPC comparisons run on; one BLAS thread."""

import os

# One BLAS thread for the whole run, the subprocesses the tests start included: on 2 cores
# threaded OpenBLAS makes the many tiny matrix exponentials and Riccati solves ~100x slower. It
# must be set before numpy loads OpenBLAS (pytest imports this file before any test module; a
# value already set is kept).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest

from qpmpc import ConstantTwist, Lemniscate, SampledReference


def wavy_reference(tmp_dir, duration: float = 25.0, h: float = 0.05) -> SampledReference:
    """A smooth time-varying reference (v and w both vary), written to and read back from CSV so
    that the CSV path is what the comparisons exercise."""
    t = np.arange(0.0, duration + h / 2, h)
    ref = SampledReference.from_twists(
        t, 0.25 + 0.1 * np.sin(0.4 * t), 0.5 * np.sin(0.3 * t), (0.5, -0.2, 0.3)
    )
    return SampledReference.from_csv(ref.to_csv(tmp_dir / "wavy.csv"))


@pytest.fixture(scope="session")
def references(tmp_path_factory):
    """``{"circle", "figure8", "csv"}`` references of the comparison tests."""
    return {
        "circle": ConstantTwist(0.3, 0.3),
        "figure8": Lemniscate(30.0, 0.4),
        "csv": wavy_reference(tmp_path_factory.mktemp("ref")),
    }


@pytest.fixture(scope="session", autouse=True)
def _terminal_cache_in_tmp(tmp_path_factory):
    """The on-disk terminal-set cache of every test lives in a temporary directory."""
    import os

    old = os.environ.get("QPMPC_CACHE_DIR")
    os.environ["QPMPC_CACHE_DIR"] = str(tmp_path_factory.mktemp("qpmpc-cache"))
    yield
    if old is None:
        os.environ.pop("QPMPC_CACHE_DIR", None)
    else:
        os.environ["QPMPC_CACHE_DIR"] = old


@pytest.fixture
def fresh_terminal_sets(monkeypatch):
    """The certified sets of a fresh process: an empty process-wide set cache and no on-disk
    store. A set's shape depends on the cells built before it (a cell next to a built one
    starts its box search from that box, docs/terminal.md), so a test that asserts when the
    set is imposed must not inherit the sets other tests of the session built (the Husky
    example of docs/bullet.md builds the circle's cell after five of its neighbours; that set
    is 60x smaller and the circle's run never imposes it)."""
    import qpmpc.terminal.cache as tc

    monkeypatch.setattr(tc, "_SHARED", {})
    monkeypatch.setenv("QPMPC_TERMINAL_CACHE", "off")
