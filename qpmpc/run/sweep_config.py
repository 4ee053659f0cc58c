"""Robustness-campaign configuration: the file format of ``qpmpc sweep --config`` and the
expansion of a campaign into runs.

A campaign file (TOML or JSON, same keys) names the axes to vary and how to combine them::

    name = "robustness"
    mode = "grid"            # every combination; or "random": `samples` seeded draws
    seed = 0
    duration = 20.0          # s per run (default: the scenario's own)
    success_bound = 0.05     # m: a run succeeds if its final position error is below
    max_fallbacks = 5        # ... and it had at most this many fallbacks
    heatmap = ["model_error", "disturbance"]   # the two axes of the success-rate map

    [axes]
    reference = ["circle", "figure8"]         # scenario names or CSV paths
    plant = ["kinematic", "dynamic"]          # + "bullet", "bullet-torque"
    controller = ["mpc", "mpc-previous"]      # any registered controller, mpc-reference
    terminal = ["lqr"]
    start_distance = [0.0, 0.3]               # m, to the left of the reference start
    start_heading = [0.0, 0.5]                # rad, added to the reference start heading
    model_error = [0.7, 1.0, 1.3]             # scale of the inner law's mass and inertia
    disturbance = [0.0, 1.0]                  # scale of the plant's disturbance
    noise = [0.0, 0.01]                       # pose measurement noise std [m, m, rad]
    friction = [1.0, 0.5]                     # the Husky's ground friction (bullet plants)
    mass_scale = [1.0, 1.5]                   # the robot's masses and inertias (dynamic, bullet)
    reference_point = ["base"]                # the Husky's: base or tracked

A top-level ``recalibrate = true`` lets the Husky's drive recalibrate in the changed world
(default false: it keeps its nominal calibration, so ``friction`` and ``mass_scale`` test
robustness).

In ``random`` mode an axis is either a list (one element drawn uniformly) or a table
``{low = .., high = ..}`` (a uniform number). Axes that are left out take their defaults
(:data:`DEFAULTS`). Each run gets its own seed from ``(seed, run_id)``, so a run's result does
not depend on which worker ran it or when.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import ConfigError

#: Value of every axis that a campaign does not vary.
DEFAULTS: dict = {
    "reference": "circle",
    "plant": "kinematic",
    "controller": "mpc",
    "terminal": "lqr",
    "start_distance": None,  # None: the scenario's own start
    "start_heading": 0.0,
    "model_error": 1.0,
    "disturbance": 1.0,
    "noise": 0.0,
    "friction": 1.0,
    "mass_scale": 1.0,
    "reference_point": "base",
}
AXES = tuple(DEFAULTS)
NUMERIC_AXES = (
    "start_distance",
    "start_heading",
    "model_error",
    "disturbance",
    "noise",
    "friction",
    "mass_scale",
)
#: Numeric axes whose values must be > 0 (the others: >= 0, ``start_heading`` any).
POSITIVE_AXES = ("friction", "mass_scale")
PLANT_KINDS = ("kinematic", "dynamic", "bullet", "bullet-torque")
REFERENCE_POINTS = ("base", "tracked")
MODES = ("grid", "random")
_TOP_KEYS = {
    "name",
    "mode",
    "seed",
    "samples",
    "duration",
    "success_bound",
    "max_fallbacks",
    "heatmap",
    "axes",
    "recalibrate",
}


@dataclass(frozen=True)
class CampaignConfig:
    """A parsed campaign: ``name``, ``mode``, ``seed``, ``samples``, ``duration`` [s],
    ``success_bound`` [m], ``max_fallbacks``, ``heatmap``, ``axes`` and ``recalibrate`` (see
    the module docstring for the meaning of each)."""

    name: str = "campaign"
    mode: str = "grid"
    seed: int = 0
    samples: int = 10
    duration: float | None = None
    success_bound: float = 0.05
    max_fallbacks: int = 5
    heatmap: tuple[str, str] | None = None
    axes: dict = field(default_factory=dict)
    recalibrate: bool = False

    def to_dict(self) -> dict:
        d = asdict(self)
        d["heatmap"] = list(self.heatmap) if self.heatmap else None
        if not self.recalibrate:  # the default: digests of files without the key stay as they were
            del d["recalibrate"]
        return d

    def digest(self) -> str:
        """A short hash of everything that decides the runs and their results, the order of the
        axes included (it orders the grid and the random draws, so it decides which run an id
        is; axes in the order of :data:`AXES` hash as before the order counted)."""
        d = self.to_dict()
        order = list(self.axes)
        if order != sorted(order, key=AXES.index):
            d["axes_order"] = order
        blob = json.dumps(d, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def varied(self) -> list[str]:
        """The axes that take more than one value."""
        out = []
        for k, v in self.axes.items():
            if isinstance(v, dict) or (isinstance(v, list) and len(v) > 1):
                out.append(k)
        return out


def _num(name: str, x, lo: float | None = None, integer: bool = False):
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ConfigError(f"{name} must be a number, got {x!r}")
    if not math.isfinite(x) or (lo is not None and x < lo):
        bound = f" >= {lo:g}" if lo is not None else ""
        raise ConfigError(f"{name} must be a finite number{bound}, got {x!r}")
    if integer and int(x) != x:
        raise ConfigError(f"{name} must be an integer, got {x!r}")
    return int(x) if integer else float(x)


def _check_value(axis: str, v) -> Any:
    if axis in NUMERIC_AXES:
        if axis == "start_distance" and v is None:
            return None
        lo = None if axis == "start_heading" else 0.0
        x = _num(f"axes.{axis}", v, lo)
        if axis in POSITIVE_AXES and x <= 0:
            raise ConfigError(f"axes.{axis} must be > 0, got {v!r}")
        return x
    if not isinstance(v, str) or not v:
        raise ConfigError(f"axes.{axis} values must be non-empty strings, got {v!r}")
    if axis == "plant" and v not in PLANT_KINDS:
        raise ConfigError(f"axes.plant: unknown plant {v!r}; choose from {', '.join(PLANT_KINDS)}")
    if axis == "reference_point" and v not in REFERENCE_POINTS:
        raise ConfigError(
            f"axes.reference_point must be one of {', '.join(REFERENCE_POINTS)}, got {v!r}"
        )
    return v


def parse_config(doc: dict, base_dir: Path | None = None) -> CampaignConfig:
    """Validate a campaign document ``doc`` (the parsed TOML/JSON) into a
    :class:`CampaignConfig`; CSV references are resolved against ``base_dir``."""
    if not isinstance(doc, dict):
        raise ConfigError("a campaign file must hold a table of settings")
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise ConfigError(f"unknown campaign keys: {', '.join(sorted(unknown))}")
    mode = doc.get("mode", "grid")
    if mode not in MODES:
        raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    raw_axes = doc.get("axes", {})
    if not isinstance(raw_axes, dict):
        raise ConfigError("axes must be a table of axis = [values]")
    bad = set(raw_axes) - set(AXES)
    if bad:
        raise ConfigError(f"unknown axes: {', '.join(sorted(bad))}; known: {', '.join(AXES)}")
    axes: dict = {}
    for k, v in raw_axes.items():
        if isinstance(v, dict):
            if mode != "random" or k not in NUMERIC_AXES or set(v) != {"low", "high"}:
                raise ConfigError(
                    f"axes.{k}: a {{low, high}} range needs mode = 'random' and a numeric axis"
                )
            lo, hi = _check_value(k, v["low"]), _check_value(k, v["high"])
            if hi < lo:
                raise ConfigError(f"axes.{k}: high must be >= low")
            axes[k] = {"low": lo, "high": hi}
            continue
        vals = v if isinstance(v, list) else [v]
        if not vals:
            raise ConfigError(f"axes.{k} must list at least one value")
        vals = [_check_value(k, x) for x in vals]
        if k == "reference" and base_dir is not None:
            vals = [x if not x.endswith(".csv") else str((base_dir / x).resolve()) for x in vals]
        axes[k] = vals
    heat = doc.get("heatmap")
    if heat is not None:
        if (
            not isinstance(heat, list)
            or len(heat) != 2
            or any(h not in AXES for h in heat)
            or heat[0] == heat[1]
        ):
            raise ConfigError(f"heatmap must name two different axes of {', '.join(AXES)}")
        heat = (heat[0], heat[1])
    dur = doc.get("duration")
    recal = doc.get("recalibrate", False)
    if not isinstance(recal, bool):
        raise ConfigError(f"recalibrate must be true or false, got {recal!r}")
    return CampaignConfig(
        name=str(doc.get("name", "campaign")),
        mode=mode,
        seed=_num("seed", doc.get("seed", 0), 0, integer=True),
        samples=_num("samples", doc.get("samples", 10), 1, integer=True),
        duration=None if dur is None else _num("duration", dur, 1e-9),
        success_bound=_num("success_bound", doc.get("success_bound", 0.05), 0.0),
        max_fallbacks=_num("max_fallbacks", doc.get("max_fallbacks", 5), 0, integer=True),
        heatmap=heat,
        axes=axes,
        recalibrate=recal,
    )


def load_config(path: str | Path) -> CampaignConfig:
    """Read the ``.toml`` or ``.json`` campaign file at ``path``."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read the campaign file {str(path)!r}: {exc.strerror}") from None
    if path.suffix.lower() == ".toml":
        try:
            import tomllib
        except ModuleNotFoundError:  # Python 3.10
            try:
                import tomli as tomllib
            except ModuleNotFoundError:
                raise ConfigError("TOML campaign files need Python 3.11+ or tomli") from None
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    elif path.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: invalid JSON: {exc}") from None
    else:
        raise ConfigError(f"the campaign file must end in .toml or .json, got {str(path)!r}")
    return parse_config(doc, path.parent)


def expand_runs(cfg: CampaignConfig) -> list[dict]:
    """The campaign's runs, in run-id order: dicts of every axis value plus ``run_id`` and
    ``seed`` (drawn from ``(cfg.seed, run_id)``)."""
    runs: list[dict] = []
    if cfg.mode == "grid":
        names = list(cfg.axes)
        for combo in itertools.product(*(cfg.axes[n] for n in names)):
            runs.append(dict(zip(names, combo, strict=True)))
    else:
        for i in range(cfg.samples):
            rng = np.random.default_rng([cfg.seed, i, 1])
            run = {}
            for n, v in cfg.axes.items():
                if isinstance(v, dict):
                    run[n] = float(rng.uniform(v["low"], v["high"]))
                else:
                    run[n] = v[int(rng.integers(len(v)))]
            runs.append(run)
    out = []
    for i, r in enumerate(runs):
        full = {k: r.get(k, DEFAULTS[k]) for k in AXES}
        full["run_id"] = i
        full["seed"] = int(np.random.SeedSequence([cfg.seed, i]).generate_state(1)[0])
        out.append(full)
    return out


__all__ = [
    "AXES",
    "DEFAULTS",
    "MODES",
    "PLANT_KINDS",
    "POSITIVE_AXES",
    "REFERENCE_POINTS",
    "CampaignConfig",
    "expand_runs",
    "load_config",
    "parse_config",
]
