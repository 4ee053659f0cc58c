"""What a campaign needs, checked before its first run (one line, exit 2 from the CLI, nothing
run), and the code revision a campaign records in its summary."""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..core.errors import ConfigError, QpmpcError
from .sweep_config import CampaignConfig


def check_controllers(cfg: CampaignConfig) -> None:
    """Every controller of the campaign is registered (or ``mpc-previous``, ``mpc-reference``)."""
    from .factory import CONTROLLERS

    known = [*CONTROLLERS, "mpc-previous", "mpc-reference"]
    for name in cfg.axes.get("controller", []):
        if name not in known:
            raise ConfigError(
                f"axes.controller: unknown controller {name!r}; choose from {', '.join(known)}"
            )


def check_references(cfg: CampaignConfig) -> None:
    """Every CSV reference of the campaign exists and reads as a reference; a Husky campaign
    has pybullet. A :class:`ConfigError` naming the first problem."""
    from ..model.references import SampledReference
    from .scenarios import SCENARIOS

    for name in cfg.axes.get("reference", []):
        if name in SCENARIOS:
            continue
        if not name.endswith(".csv"):
            raise ConfigError(
                f"axes.reference: {name!r} is neither a scenario "
                f"({', '.join(SCENARIOS)}) nor a .csv file"
            )
        if not Path(name).is_file():
            raise ConfigError(f"axes.reference: no such file {name!r}")
        try:
            SampledReference.from_csv(name)
        except QpmpcError as exc:
            raise ConfigError(f"axes.reference: {' '.join(str(exc).split())}") from None
    if any(str(p).startswith("bullet") for p in cfg.axes.get("plant", [])):
        from ..plants.bullet_world import INSTALL_HINT, have_pybullet

        if not have_pybullet():
            raise ConfigError(f"axes.plant: {INSTALL_HINT}")


def check_output(cfg: CampaignConfig, out: str | Path) -> Path:
    """``out`` is a directory this campaign can write (made, and a temporary file written and
    removed in it) that holds no other campaign; a :class:`ConfigError` otherwise."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".qpmpc-write-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"--out {str(out)!r}: cannot write there ({exc.strerror})") from None
    meta = out / "campaign.json"
    if meta.exists():
        try:
            old = json.loads(meta.read_text())
        except (OSError, json.JSONDecodeError):
            old = {}
        if old.get("digest") != cfg.digest():
            raise ConfigError(
                f"{out} holds another campaign (its campaign.json differs); use a new --out"
            )
    return out


def check_campaign(cfg: CampaignConfig, out: str | Path) -> Path:
    """Everything a campaign needs, checked before its first run: controllers, reference files,
    the plants' packages and the output directory (:func:`check_output`)."""
    check_controllers(cfg)
    check_references(cfg)
    return check_output(cfg, out)


def code_revision() -> dict:
    """The code a campaign ran: ``{"version", "commit", "dirty"}`` (``commit`` of the git
    checkout holding this package, None outside one; ``dirty``: uncommitted changes there)."""
    import subprocess

    from ..core.version import __version__

    root = Path(__file__).resolve().parents[2]
    info: dict = {"version": __version__, "commit": None, "dirty": None}
    try:
        sha = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--", "qpmpc"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return info
    info["commit"], info["dirty"] = sha or None, bool(status.strip())
    return info


__all__ = [
    "check_campaign",
    "check_controllers",
    "check_output",
    "check_references",
    "code_revision",
]
