"""Named scenarios: a reference, a robot start, bounds, horizon and duration.

The paper does not state its input bounds or the robot's start; the choices here are documented
in the README and chosen so that the bounds are active during the start transient.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from ..core.errors import QpmpcError
from ..model.references import ConstantTwist, Lemniscate, Reference


@dataclass(frozen=True)
class Scenario:
    """A named closed-loop test case.

    ``name``: the CLI name; ``description``: one line for ``qpmpc scenarios``;
    ``make_reference``: a callable returning a fresh :class:`~qpmpc.model.references.Reference`;
    ``pose0``: robot start (x [m], y [m], theta [rad]); ``config``: keyword arguments for
    :class:`~qpmpc.MPCConfig` (bounds, horizon, dt, weights); ``duration`` [s].
    """

    name: str
    description: str
    make_reference: Callable[[], Reference]
    pose0: tuple[float, float, float]
    duration: float
    config: dict = field(default_factory=dict)

    def reference(self) -> Reference:
        """A fresh instance of the scenario's reference."""
        return self.make_reference()


_PAPER_START = (0.0, 0.0, math.pi / 3)


def _paper_case(name: str, what: str, w_r: float) -> Scenario:
    """One of the paper's two section-4 cases (``v_r = 0.015 m/s``, the robot 0.14 m off)."""
    return Scenario(
        name,
        f"{what} from (0, 0, pi/3); robot starts (-0.1, -0.1, 0); v_max=0.1, w_max=0.5",
        lambda: ConstantTwist(0.015, w_r, _PAPER_START, name=name),
        (-0.1, -0.1, 0.0),
        60.0,
        {"v_max": 0.1, "w_max": 0.5},
    )


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        _paper_case("paper-line", "paper case 1: straight line v_r=0.015 m/s", 0.0),
        _paper_case("paper-circle", "paper case 2: circle v_r=0.015 m/s, w_r=0.04 rad/s", 0.04),
        Scenario(
            "circle",
            "circle of radius 1 m, v_r=w_r=0.3 from (0, 0, 0); robot starts (-0.3, -0.3, -0.5); "
            "v_max=0.5, w_max=1.0",
            lambda: ConstantTwist(0.3, 0.3, (0.0, 0.0, 0.0), name="circle"),
            (-0.3, -0.3, -0.5),
            30.0,
            {},
        ),
        Scenario(
            "figure8",
            "Gerono lemniscate, period 30 s, peak speed 0.4 m/s, from (0, 0) heading 45 deg; "
            "robot starts (-0.2, 0.2, 0.3); v_max=0.5, w_max=1.0",
            lambda: Lemniscate(period=30.0, peak_speed=0.4, name="figure8"),
            (-0.2, 0.2, 0.3),
            60.0,
            {},
        ),
    )
}


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``; :class:`~qpmpc.core.errors.QpmpcError` lists the known ones."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise QpmpcError(
            f"unknown scenario {name!r}; known scenarios: {', '.join(SCENARIOS)}"
        ) from None
