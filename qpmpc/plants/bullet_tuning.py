"""The MPC weights the Husky runs with (``--plant bullet``, the Husky campaigns, the bench).

The paper's weights (``Q = 0.5 I``, ``P = 0.2 I``) are chosen for the ideal unicycle, whose
commands take effect at once. On the Husky the commanded twist arrives through an inner loop
fighting stick-slip contact (the yaw rate creeps for seconds, a skid-steer robot's forward speed
sags while it turns), so the MPC needs more feedback on position for the same effort: ``Q`` on
``x, y`` four times the paper's, the heading weight and ``P`` unchanged. Measured (figure8,
circle, a smooth CSV, an S-curve; both drives; base rms after 5 s, docs/bullet.md): 1-40 % lower
on every one, never higher; the certified terminal sets are certified for these weights like for
any others. Importable without pybullet.
"""

from __future__ import annotations

#: Diagonal of the state weight ``Q`` (x, y, theta) of the MPC on the Husky.
HUSKY_Q = (2.0, 2.0, 0.5)

#: Plant names (CLI, campaigns) that are the Husky.
HUSKY_PLANTS = ("bullet", "bullet-torque")


def husky_config(cfg_kw: dict) -> dict:
    """``cfg_kw`` (MPCConfig keywords) with the Husky's ``Q`` unless it sets one itself."""
    out = dict(cfg_kw)
    out.setdefault("Q", HUSKY_Q)
    return out


__all__ = ["HUSKY_PLANTS", "HUSKY_Q", "husky_config"]
