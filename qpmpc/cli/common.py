"""Shared pieces of the ``qpmpc`` subcommands: the usage error, the one-line-error parser,
argument converters, the progress bar, checks of output paths and of run sizes.

Subcommand modules import from here (never from :mod:`qpmpc.cli.main`), so imports run one way:
``cli -> cli_<command> -> cli_common``.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path

from ..core.errors import QpmpcError
from ..core.io_utils import check_output_dir, check_output_file, probe_writable
from .progress import Progress

#: Largest number of control samples (``duration / dt``) one run may have: the run's arrays
#: stay in the hundreds of MB and its time in minutes.
MAX_STEPS = 1_000_000
#: Largest prediction horizon: the QP has about ``5 N`` variables and ``8 N`` constraints.
MAX_HORIZON = 1000
#: Largest ``steps * horizon`` (the work of a run is about proportional to it).
MAX_STAGE_STEPS = 40_000_000
#: Largest number of inner-loop substeps of a dynamic-plant run (``duration * inner_rate``).
MAX_INNER_STEPS = 100_000_000


class CLIError(QpmpcError):
    """A usage error: printed as one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (argparse's default also prints usage)."""

    def error(self, message: str):
        raise CLIError(message)


def _number(name: str, s: str) -> float:
    try:
        return float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name} must be a number, got {s!r}") from None


def float_arg(name: str, positive: bool = True):
    """Converter: a finite number (``> 0`` when ``positive``); ``inf``/``nan`` in any case
    refused."""

    def conv(s: str) -> float:
        v = _number(name, s)
        if not math.isfinite(v) or (positive and v <= 0):
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > 0, got {s!r}")
        return v

    return conv


def checked_float_arg(name: str, positive: bool, allow_zero: bool = False):
    """Converter with the messages of ``verify-terminal``: "must be finite", "must be > 0" or
    "must be >= 0"."""

    def conv(s: str) -> float:
        v = _number(name, s)
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {s!r}")
        if positive and (v < 0 or (v == 0 and not allow_zero)):
            what = ">= 0" if allow_zero else "> 0"
            raise argparse.ArgumentTypeError(f"{name} must be {what}, got {s!r}")
        return v

    return conv


def int_arg(name: str, minimum: int = 1, maximum: int | None = None):
    """Converter: an integer in ``[minimum, maximum]``."""

    def conv(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {s!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"{name} must be >= {minimum}, got {v}")
        if maximum is not None and v > maximum:
            raise argparse.ArgumentTypeError(f"{name} must be <= {maximum}, got {v}")
        return v

    return conv


def pose_arg(s: str) -> tuple[float, float, float]:
    """Converter of ``--initial-pose X,Y,THETA`` [m, m, rad]."""
    try:
        vals = tuple(float(p) for p in s.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(
            f"--initial-pose must be three finite numbers X,Y,THETA, got {s!r}"
        )
    return vals


def pair_arg(name: str, positive: bool = False):
    """Converter: ``A,B`` (or one number ``A`` meaning ``A,A``), finite (``> 0`` if
    ``positive``)."""

    def conv(s: str) -> tuple[float, float]:
        try:
            vals = tuple(float(p) for p in s.split(","))
        except ValueError:
            vals = ()
        if len(vals) == 1:
            vals = (vals[0], vals[0])
        ok = len(vals) == 2 and all(math.isfinite(v) for v in vals)
        if ok and positive:
            ok = all(v > 0 for v in vals)
        if not ok:
            need = " > 0" if positive else ""
            raise argparse.ArgumentTypeError(
                f"{name} must be two finite numbers{need} A,B, got {s!r}"
            )
        return vals  # type: ignore[return-value]

    return conv


def choice(name: str, value: str | None, choices) -> None:
    """Raise :class:`CLIError` unless ``value`` is ``None`` or one of ``choices``."""
    if value is not None and value not in choices:
        raise CLIError(f"{name} must be one of {', '.join(choices)}, got {value!r}")


def prove_writable(flag: str, directory: str | Path) -> None:
    """Prove, before any work, that files can be written into ``directory``: create it (and its
    missing parents), write and remove a temporary file in it, then remove the directories this
    made (nothing is left behind). Permission bits are not trusted (``os.access`` says yes to
    root under ``/proc`` or on a read-only mount). :class:`CLIError` naming ``flag`` if not."""
    path = Path(directory)
    made = []
    probe = path
    while not probe.exists() and probe.parent != probe:
        made.append(probe)
        probe = probe.parent
    try:
        probe_writable(path)
    except OSError as exc:
        raise CLIError(
            f"{flag}: cannot create or write into {str(path)!r}: {exc.strerror or exc}"
        ) from None
    finally:
        for d in made:  # deepest first
            try:
                d.rmdir()
            except OSError:
                break


def output_file(flag: str, path: str | None, suffixes: tuple[str, ...]) -> None:
    """Check an output file flag (``--json``, ``--plot``) before any work starts: its suffix,
    that it is not a directory, and (:func:`prove_writable`) that its directory takes files."""
    if path is not None:
        p = check_output_file(path, suffixes, what=flag, error=CLIError)
        prove_writable(flag, p.parent)


def output_dir(flag: str, path: str | Path) -> Path:
    """Check an output directory flag (``--out``) before any work starts (:func:`prove_writable`;
    nothing is left behind)."""
    p = check_output_dir(path, what=flag, error=CLIError)
    prove_writable(flag, p)
    return p


def add_strict_argument(parser) -> None:
    """``--strict``: refuse a reference CSV whose poses do not follow its twist columns."""
    parser.add_argument(
        "--strict",
        action="store_true",
        help="refuse a --reference CSV whose poses do not follow its v, omega columns "
        "(default: a one-line warning)",
    )


def read_reference(path: str, strict: bool = False):
    """``SampledReference.from_csv(path, strict)``; its
    :class:`~qpmpc.core.errors.ReferenceDataWarning` is printed as one line ``qpmpc: warning:
    ...`` on stderr (other warnings pass through)."""
    from ..core.errors import ReferenceDataWarning
    from ..model.references import SampledReference

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ReferenceDataWarning)
        reference = SampledReference.from_csv(path, strict=strict)
    for w in caught:
        if issubclass(w.category, ReferenceDataWarning):
            print(f"qpmpc: warning: {' '.join(str(w.message).split())}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return reference


def check_run_size(duration: float, dt: float, horizon: int = 1, inner_rate: float | None = None):
    """Refuse runs that cannot fit in memory or reasonable time, with a one-line reason.

    ``duration`` and ``dt`` [s], ``horizon`` in stages, ``inner_rate`` [Hz] of a dynamic plant.
    """
    ratio = duration / dt
    if not ratio <= MAX_STEPS:  # also catches an overflow to inf
        raise CLIError(
            f"duration / dt = {duration:g} / {dt:g} = {ratio:.4g} control steps; at most "
            f"{MAX_STEPS} per run (shorten --duration or raise --dt)"
        )
    steps = math.ceil(ratio - 1e-9)
    if horizon > MAX_HORIZON:
        raise CLIError(f"--horizon {horizon}: at most {MAX_HORIZON} (the QP grows with 5 N)")
    if steps * horizon > MAX_STAGE_STEPS:
        raise CLIError(
            f"{steps} steps x horizon {horizon} = {steps * horizon} QP stages; at most "
            f"{MAX_STAGE_STEPS} per run (shorten --duration or --horizon)"
        )
    if inner_rate is not None and duration * inner_rate > MAX_INNER_STEPS:
        raise CLIError(
            f"duration x inner rate = {duration:g} s x {inner_rate:g} Hz = "
            f"{duration * inner_rate:.3g} inner-loop steps; at most {MAX_INNER_STEPS:.0e}"
        )
    return steps


def require_matplotlib() -> None:
    """Fail before the run (exit 2) when a plot is asked for and matplotlib is missing."""
    from ..run.plotting import _pyplot

    _pyplot()


__all__ = [
    "CLIError",
    "add_strict_argument",
    "MAX_HORIZON",
    "MAX_INNER_STEPS",
    "MAX_STAGE_STEPS",
    "MAX_STEPS",
    "Parser",
    "Progress",
    "check_run_size",
    "checked_float_arg",
    "choice",
    "float_arg",
    "int_arg",
    "output_dir",
    "output_file",
    "pair_arg",
    "pose_arg",
    "prove_writable",
    "read_reference",
    "require_matplotlib",
]
