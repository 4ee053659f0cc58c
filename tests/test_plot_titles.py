"""What the figures say (issue 21): the run plot's title names scenario, controller and plant;
the campaign heat map has units and says what a cell pools; Figure 3 has a panel for the start.

The figures are real matplotlib figures; a spy on ``Figure.savefig`` reads them as written.
"""

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from matplotlib.figure import Figure  # noqa: E402

from qpmpc import ConstantTwist, MPCConfig, TrackingMPC, simulate  # noqa: E402


@pytest.fixture
def saved(monkeypatch):
    """Every figure saved during the test: ``{"suptitle", "axes": [(title, xlabel, ylabel,
    xlim)]}``."""
    out: list[dict] = []
    original = Figure.savefig

    def spy(fig, *args, **kw):
        out.append(
            {
                "suptitle": fig.get_suptitle(),
                "axes": [
                    (a.get_title(), a.get_xlabel(), a.get_ylabel(), a.get_xlim()) for a in fig.axes
                ],
            }
        )
        return original(fig, *args, **kw)

    monkeypatch.setattr(Figure, "savefig", spy)
    return out


@pytest.fixture(scope="module")
def short_run():
    ref = ConstantTwist(0.3, 0.3)
    mpc = TrackingMPC(MPCConfig.from_terminal("none", horizon=5), ref)
    return simulate(mpc, ref, (-0.1, 0.1, 0.0), 1.0)


def test_run_plot_title_names_the_run(saved, short_run, tmp_path):
    from qpmpc.run.plotting import plot_run

    plot_run(short_run, tmp_path / "r.png", title="scenario circle: controller mpc, plant dynamic")
    (fig,) = saved
    assert fig["suptitle"].startswith("scenario circle: controller mpc, plant dynamic\n")
    assert "10 steps x 0.1 s" in fig["suptitle"] and "closed-loop cost" in fig["suptitle"]


def _rows():
    rows = []
    for plant in ("dynamic", "bullet-torque"):
        for ctrl in ("mpc", "lqr-law"):
            for d in (0.0, 6.0):
                for noise in (0.0, 0.03):
                    row = {"plant": plant, "controller": ctrl, "model_error": 1.0}
                    row.update(disturbance=d, noise=noise, success=d == 0.0 or ctrl == "mpc")
                    rows.append(row)
    return rows


def test_pooled_axes_are_the_other_varied_axes():
    from qpmpc.run.sweep_plots import pooled_axes

    assert pooled_axes(_rows(), ("disturbance", "noise")) == [("plant", 2), ("controller", 2)]
    assert pooled_axes(_rows(), ("plant", "controller")) == [("disturbance", 2), ("noise", 2)]


def test_heatmap_has_units_and_says_what_a_cell_pools(saved, tmp_path):
    from qpmpc.run.sweep_config import CampaignConfig
    from qpmpc.run.sweep_plots import plot_heatmap, success_grid

    cfg = CampaignConfig(success_bound=0.02, max_fallbacks=5)
    plot_heatmap(_rows(), ("disturbance", "noise"), tmp_path / "h.png", cfg)
    title, xlabel, ylabel, _ = saved[0]["axes"][0]
    assert "[x the plant's nominal amplitude]" in xlabel and "[m for x, y; rad" in ylabel
    assert "final position error < 2 cm and at most 5 fallbacks" in title
    assert "pools the runs at its two values over plant (2 values), controller (2 values)" in title
    _, _, rate, count = success_grid(_rows(), ("disturbance", "noise"))
    assert (count == 4).all()  # 2 plants x 2 controllers pooled in every cell
    np.testing.assert_allclose(rate, [[1.0, 0.5], [1.0, 0.5]])


def test_figure3_has_a_start_panel_per_case(saved, short_run, tmp_path):
    from qpmpc.run.paper_figures import START_WINDOW, plot_figure3

    plot_figure3({"case1": short_run, "case2": short_run}, tmp_path / "f3.png")
    axes = saved[0]["axes"]
    assert len(axes) == 4 * 4  # 4 rows x (whole run + start) x 2 cases
    starts = [a for a in axes if a[0].startswith("first")]
    assert len(starts) == 2 and all(a[3] == (0.0, START_WINDOW) for a in starts)
    assert "inner-loop cascade" in saved[0]["suptitle"]
