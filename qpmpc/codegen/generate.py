"""Step 1 of 3 (generate): write a self-contained C99 project for a configured TrackingMPC.

The project holds OSQP's generated solver (``parameters="matrices"``), our step around it
(``PREFIX_step.c`` from the templates in the ``codegen/`` data folder), the constant tables
(``PREFIX_data.c``: index maps of :class:`~qpmpc.mpc.layout.QPLayout`, terminal cells, LQR
tables), a CMakeLists.txt, a Makefile, a test/bench driver and a manifest
``qpmpc_codegen.json``. Nothing is compiled here (see :mod:`qpmpc.codegen.build`).
"""

from __future__ import annotations

import hashlib
import json
import keyword
import os
import re
import shutil
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ..core.io_utils import probe_writable
from ..model.models import SERIES_BELOW
from ..mpc.linearization import TWIST_REUSE_TOL
from ..mpc.qp import TrackingQP
from . import data_c, grid_emit, tables
from . import parameters as osqp_parameters
from .cformat import array, num
from .errors import CodegenError
from .iteration_cap import resolve_max_iter
from .osqp_const import constant_arrays
from .osqp_pool import bound_accessors, pool_arrays
from .osqp_rename import prefix_osqp_symbols
from .precision import check_precision, convert_project

#: C keywords (C99) and names a prefix must not take.
_C_RESERVED = set(
    "auto break case char const continue default do double else enum extern float for goto "
    "if inline int long register restrict return short signed sizeof static struct switch "
    "typedef union unsigned void volatile while _Bool _Complex _Imaginary osqp main".split()
)
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,39}$")
MANIFEST = "qpmpc_codegen.json"
#: ``MPCConfig.terminal_twists`` the generator emits (``qpmpc codegen`` defaults to the grid).
TERMINAL_TWISTS = ("reference", "grid")


@dataclass
class GeneratedProject:
    """A generated C project: ``directory``, ``prefix``, ``digest`` (sha256 of every generated
    file, OSQP's timestamps removed), ``manifest`` (sizes and options, also in
    ``qpmpc_codegen.json``)."""

    directory: Path
    prefix: str
    digest: str
    manifest: dict

    @property
    def library(self) -> Path:
        """Path of the shared library :func:`~qpmpc.codegen.build` produces."""
        return self.directory / f"lib{self.prefix}.so"

    @property
    def driver(self) -> Path:
        """Path of the test/bench driver executable."""
        return self.directory / f"{self.prefix}_driver"


def template_dir() -> Path:
    """The C data folder (``templates/``): the repository's top-level ``codegen/``, which
    setuptools maps into the package as ``qpmpc._codegen_data`` (editable install, wheel and
    sdist alike; see ``[tool.setuptools.package-dir]``)."""
    try:
        p = Path(str(resources.files("qpmpc._codegen_data")))
    except ModuleNotFoundError:  # e.g. an editable install made before the mapping: reinstall
        raise CodegenError(
            "qpmpc._codegen_data (the C templates) is not installed: reinstall qpmpc "
            "(pip install -e . in a checkout)"
        ) from None
    if not (p / "templates").is_dir():
        raise CodegenError(f"C templates not found in {p} (qpmpc._codegen_data): broken install")
    return p


def check_prefix(prefix: str) -> str:
    """``prefix`` if it is a usable C identifier (<= 40 characters, not a keyword)."""
    # fullmatch: ``$`` of ``match`` also matches before a trailing newline ("a\n")
    if not isinstance(prefix, str) or not _IDENT.fullmatch(prefix) or prefix in _C_RESERVED:
        raise CodegenError(
            f"prefix must be a C identifier of at most 40 characters (letters, digits, '_', "
            f"not starting with a digit, not a C keyword), got {prefix!r}"
        )
    if keyword.iskeyword(prefix):
        raise CodegenError(f"prefix {prefix!r} is a reserved word")
    return prefix


def check_output_dir(out: str | os.PathLike) -> Path:
    """Create ``out`` if needed and check that files can be written into it; returns the
    absolute path."""
    path = Path(out).absolute()
    try:
        probe_writable(path)
    except OSError as exc:
        raise CodegenError(f"cannot write into output directory {str(path)!r}: {exc}") from None
    if not path.is_dir():
        raise CodegenError(f"output path {str(path)!r} is not a directory")
    return path


def _check_controller(mpc) -> None:
    from ..mpc.controller import TrackingMPC

    if not isinstance(mpc, TrackingMPC):
        raise CodegenError(f"need a TrackingMPC, got {type(mpc).__name__}")
    st = mpc.settings
    if st.relinearization != "exact" and (st.linearization == "previous" or st.sqp_iterations > 1):
        raise CodegenError(
            "the generated controller supports relinearization='exact' only (the ZOH of the "
            f"frozen linearization needs a matrix exponential), got "
            f"{mpc.settings.relinearization!r}"
        )
    if getattr(mpc.config.solver, "rescue", None):
        raise CodegenError(
            f"SolverSettings(rescue={mpc.config.solver.rescue!r}) has no C counterpart (the "
            "generated step uses OSQP only); generate with rescue=None"
        )
    if mpc.config.terminal_set not in ("none", "lqr"):
        raise CodegenError(
            f"terminal_set {mpc.config.terminal_set!r} is not supported in C (use 'lqr' or 'none')"
        )


# ---------------------------------------------------------------------- C emission
_num, _array = num, array  # the names firmware.py and older callers import


def _render(text: str, subs: dict[str, str]) -> str:
    for k, v in subs.items():
        text = text.replace(f"@{k}@", v)
    left = re.findall(r"@[A-Za-z_]+@", text)
    if left:
        raise CodegenError(f"unfilled template fields {sorted(set(left))}")
    return text


def _data_files(
    mpc,
    qp: TrackingQP,
    prefix: str,
    duration: float | None,
    fixed=None,
    single: bool = False,
    max_iter: int = 400,
) -> tuple[str, str, dict]:
    """``(PREFIX_data.h, PREFIX_data.c, manifest part)``; ``fixed``: the model of a
    ``"vectors"`` solver (:class:`~qpmpc.codegen.parameters.FixedModel`), else ``None``;
    ``max_iter``: the build's iteration cap."""
    tab = _data_tables(mpc, qp, duration, fixed, max_iter)
    mode, twists, fl, dare, cells = (tab[k] for k in ("mode", "twists", "fl", "dare", "cells"))
    header = data_c.data_header(prefix, qp.layout, tab)
    source = data_c.data_source(prefix, qp.layout, tab)
    gt = tab["grid"]
    manifest = {
        "terminal_mode": ["cost", "cost-dare-table", "certified-cells", "certified-grid"][mode],
        "terminal_twists": "grid" if gt is not None else "reference",
        "terminal_sets": gt.n_sets if gt is not None else (0 if cells is None else len(cells.sets)),
        "terminal_cells": len(gt.cell_set) if gt is not None else (
            0 if cells is None else len(cells.keys)),
        "dare_table": 0 if dare is None else len(dare.keys),
        "fallback_lqr_table": int(gt.lqr_K.size // 6) if gt is not None else len(fl.keys),
        "twists_tabulated": len(twists),
        "max_iter": int(max_iter),
        "table_bytes": data_c.table_bytes(qp.layout, tab, single),
    }  # fmt: skip
    return header, source, manifest


def _step_constants(mpc, lay, max_iter: int) -> dict:
    """The macros of the QP layout, the solver settings (with the build's iteration cap
    ``max_iter``) and the linearization (everything but the terminal tables)."""
    s = mpc.config.solver
    return {
        "IX_U": lay.ix_u,
        "IX_S": lay.ix_s,
        "IR_BOX": lay.ir_box,
        "IR_TERM": lay.ir_term,
        "IR_SLACK": lay.ir_slack,
        "PENALTY": _num(lay.penalty),
        "UNSCALE_OBJ": _num(lay.unscale_obj),
        "SCALED": int(lay.scaled),
        "EPS_ABS": _num(s.eps_abs),
        "EPS_REL": _num(s.eps_rel),
        "BOX_TOL": _num(s.box_tolerance),
        "SLACK_TOL": _num(s.slack_tolerance),
        "STEP_TOL": _num(s.step_tolerance),
        "MAX_ITER_RESIDUAL": _num(s.max_iter_residual),
        "CUT_TOL": _num(s.terminal_cut_tolerance),
        "CUT_ROUNDS": int(mpc.config.terminal_cut_rounds),
        "MAX_ITER": int(max_iter),
        "CHECK_TERMINATION": int(s.check_termination),
        "FIRST_CHECK": int(s.first_check),
        "RHO": _num(s.rho),
        "ACCEPT_INACCURATE": int(bool(s.accept_inaccurate)),
        "ACCEPT_MAX_ITER": int(bool(s.accept_max_iter)),
        "WARM_START": int(bool(s.warm_start)),
        "TWIST_REUSE_TOL": _num(TWIST_REUSE_TOL) if TWIST_REUSE_TOL > 0 else "0.0",
        "SERIES_BELOW": _num(SERIES_BELOW),
        "LIN_PREVIOUS": int(mpc.settings.linearization == "previous"),
        "SQP_ITERATIONS": int(mpc.settings.sqp_iterations),
        "COLD_START_ITERATIONS": int(mpc.settings.cold_start_iterations),
    }


def _data_tables(
    mpc, qp: TrackingQP, duration: float | None, fixed=None, max_iter: int = 400
) -> dict:
    """The numbers the data files hold: ``defs`` (macros), LQR/DARE twist tables, cells."""
    cfg, lay = mpc.config, qp.layout
    twists = tables.twist_grid(mpc, duration)
    term = mpc.terminal
    mode = {"none": 0 if cfg.terminal_cost == "paper" else 1, "lqr": 2}[cfg.terminal_set]
    grid = None
    if mode == 2 and cfg.terminal_twists == "grid":
        # The grid: its sets and the LQR grid that is both the cost-only terminal cost and the
        # fallback law's gain (mpc.safe.lqr is the same table).
        mode, grid = 3, grid_emit.tables_of(term)
        if mpc.safe.lqr is not term.fallback_lqr:
            raise CodegenError("the fallback law of a grid controller must use its LQR grid")
    fl = dare = cells = None
    if mode != 3:
        fl = tables.lqr_table(mpc.safe.lqr, tables.sample_time_twists(mpc, duration), "K")
    term_lqr = getattr(term, "_fallback", None) or getattr(term, "_lqr", None)
    if term_lqr is None:
        term_lqr = tables.LQRCache(cfg.dt, cfg.Q, cfg.P, v_floor=0.05 * cfg.v_max)
    if mode == 3:
        pass
    elif mode == 2:
        slots = cfg.terminal_slots > 0  # (M slot rows: the sets may have more)
        cells = tables.cell_tables(term, twists, cfg.terminal_cost, lay.m, slots)
        # DARE cost only where no set is found (cost-only ingredients).
        none_tw = np.array(
            [tw for tw in np.unique(twists, axis=0) if term.cache.lookup(*map(float, tw)) is None]
        ).reshape(-1, 2)
        dare = tables.lqr_table(term_lqr, none_tw if len(none_tw) else twists[:1], "P_f")
    else:
        dare = tables.lqr_table(term_lqr, twists if mode == 1 else twists[:1], "P_f")
    P = np.asarray(cfg.P, float)  # the input weight (C: PREFIX_P)
    defs = {
        **_step_constants(mpc, lay, max_iter),
        "TERM_MODE": mode,
        "TERM_COST_LQR": int(cfg.terminal_cost == "lqr"),
        "DARE_RES": _num(dare.resolution) if dare is not None else "0.0",
        "FLQR_RES": _num(fl.resolution) if fl is not None else "0.0",
        "VECTORS": int(fixed is not None),
    }
    if grid is not None:
        defs.update(grid_emit.defs(grid))
        defs.update(
            ACTIVATE_BELOW=_num(term.activate_below),
            DEACTIVATE_ABOVE=_num(term.deactivate_above),
        )
    if cells is not None:
        prm = cells.params
        defs.update(
            SET_V_MIN=_num(prm.v_min),
            SET_V_LOG_STEP=_num(prm.v_log_step),
            SET_W_STEP_REL=_num(prm.w_step_rel),
            SET_MAX_LEVEL=int(prm.max_level),
            ACTIVATE_BELOW=_num(term.activate_below),
            DEACTIVATE_ABOVE=_num(term.deactivate_above),
        )
    held0 = np.zeros((qp.N, 2)) if fixed is None else fixed.held
    # Ax0: the layout's initial values, or the fixed model's (set into qp before the export).
    return dict(mode=mode, twists=twists, fl=fl, dare=dare, cells=cells, defs=defs, P=P,
                held0=held0, Ax0=qp.Ax.copy(), grid=grid)  # fmt: skip


def _digest(directory: Path) -> str:
    """sha256 of every file of the project (sorted paths; OSQP's timestamp lines dropped)."""
    hsh = hashlib.sha256()
    for p in sorted(directory.rglob("*")):
        if not p.is_file() or p.name == MANIFEST or p.suffix in (".o", ".so", ".a"):
            continue
        if p.name.endswith("_driver") or p.name == "emosqp":
            continue
        text = p.read_bytes()
        text = re.sub(rb"autogenerated by OSQP on [^\n]*", b"", text)
        hsh.update(str(p.relative_to(directory)).encode() + b"\0" + text + b"\0")
    return hsh.hexdigest()


def set_rows(mpc, duration: float | None) -> int:
    """The most rows among the certified sets tabulated for the run (:func:`tables.twist_grid`)
    and the controller's own QP's rows."""
    if mpc.config.terminal_set != "lqr":
        return mpc.qp.m
    if mpc.config.terminal_twists == "grid":
        return max(mpc.qp.m, mpc.terminal.max_set_rows)
    cells = tables.cell_tables(
        mpc.terminal, tables.twist_grid(mpc, duration), mpc.config.terminal_cost
    )
    return max(mpc.qp.m, int(cells.rows.max()) if cells.sets else 0)


def terminal_rows(mpc, duration: float | None) -> int:
    """Terminal rows of the generated QP: :func:`set_rows`, at most ``terminal_slots`` (slot
    rows). A Python controller built with ``terminal_rows=`` this number solves the same QP."""
    return mpc.qp_terminal_rows(set_rows(mpc, duration))


def _osqp_solver(
    mpc, path: Path, prefix: str, mode: str, fixed, m: int, single: bool = False
) -> TrackingQP:
    """A fresh solver of the controller's QP with ``m`` terminal rows and the controller's
    fixed scaling (with the fixed model of a ``"vectors"`` build), exported by OSQP's code
    generation into ``path``."""
    cfg = mpc.config
    qp = TrackingQP(
        cfg.horizon, cfg.dt, cfg.Q, cfg.P, n_terminal_rows=m,
        soft_terminal=cfg.terminal_soft, terminal_penalty=cfg.terminal_penalty,
        settings=cfg.solver, scaling=mpc.qp.layout.scaling,
    )  # fmt: skip
    if fixed is not None:
        # The one model of the run goes into the solver (and its factorization) before export.
        qp.set_dynamics(fixed.A, fixed.B)
        qp.push()
    try:
        qp.solver.codegen(
            str(path), parameters=mode, prefix=f"{prefix}_osqp_", force_rewrite=True,
            compile=False, extension_name=None, use_float=single,
        )  # fmt: skip
    except (AssertionError, OSError) as exc:
        raise CodegenError(f"OSQP code generation failed: {exc}") from None
    for stale in ("emosqp.c", "Makefile"):
        (path / stale).unlink(missing_ok=True)
    return qp


def _manifest(mpc, lay, prefix: str, mode: str, tab_info: dict, precision: str) -> dict:
    """The manifest's sizes and options (``qpmpc_codegen.json``; the digest comes last)."""
    cfg = mpc.config
    return {
        "prefix": prefix, "horizon": lay.N, "dt": cfg.dt, "n_var": lay.n, "n_con": lay.n_con,
        "nnz_A": int(lay.Ax0.size), "nnz_hess": int(lay.hess_x0.size),
        "terminal_rows": lay.m, "scaled": lay.scaled, "osqp_parameters": mode,
        "v_max": cfg.v_max,
        "w_max": cfg.w_max, "linearization": mpc.settings.linearization,
        "sqp_iterations": mpc.settings.sqp_iterations,
        "cold_start_iterations": mpc.settings.cold_start_iterations, **tab_info,
        "precision": precision,
        "config": cfg.to_dict(),
        "certified_cells": int(getattr(mpc.terminal, "cells", 0)),
    }  # fmt: skip


def _osqp_sources(path: Path, prefix: str, mode: str, single: bool) -> dict:
    """OSQP's exported sources made fit for our use (prefixed symbols, constants ``const``,
    scratch arrays pooled, the bound accessors); returns the manifest's counts."""
    renamed = prefix_osqp_symbols(path, prefix)
    constant = constant_arrays(path, prefix, mode)
    pooled = pool_arrays(path, prefix, single)
    bound_accessors(path, prefix)
    return {
        "osqp_symbols_prefixed": len(renamed),
        "osqp_const_arrays": len(constant),
        "osqp_pooled_arrays": pooled["arrays"],
        "osqp_pool_bytes_saved": pooled["bytes_saved"],
    }


def _multi(mpc, mode: str) -> str:
    """``PREFIX_MULTI_SOLVE``: "1" where a step may solve several QPs (RTI's cold start, SQP
    iterations; never with fixed matrices), else "0"."""
    st = mpc.settings
    multi = st.linearization == "previous" or int(st.sqp_iterations) > 1
    return str(int(mode == "matrices" and multi))


def _scratch(lay) -> int:
    """Reals of the workspace's scratch buffer: the warm start's x, y; in a scaled build also
    the scaled q, l, u (one call) and the scaled P, A (one call)."""
    n = lay.n + lay.n_con
    if lay.scaled:
        n = max(n, lay.n + 2 * lay.n_con, lay.hess_x0.size + lay.Ax0.size)
    return n


def generate(
    mpc,
    out: str | os.PathLike,
    prefix: str = "qpmpc",
    duration: float | None = None,
    parameters: str = "auto",
    precision: str = "double",
    max_iter: int | None = None,
) -> GeneratedProject:
    """Write the C project of the controller ``mpc`` into ``out``.

    Parameters
    ----------
    mpc : TrackingMPC
        A configured controller: either linearization (``"previous"``, RTI, and extra SQP
        iterations with ``relinearization="exact"``), terminal set ``"lqr"`` or ``"none"``.
        Only its configuration, settings, reference and terminal tables are used; its OSQP
        solver is set up afresh (same state as a new controller's).
    out : path
        Output directory (created; must be writable).
    prefix : str
        C identifier prefixed to every public symbol and file.
    duration : float, optional
        Run length [s]: tabulate the twists met at the sample times and horizon ends of a run
        of that length from ``t = 0``; without it, the reference's twist samples (its span or
        one period). Twists outside the tables get cost-only terminal ingredients.
    parameters : {"auto", "matrices", "vectors"}
        OSQP's embedded mode (:mod:`qpmpc.codegen.parameters`): ``"vectors"`` (no matrix
        updates, no factorization code) where the QP's matrices never change over the run
        (constant twist, no terminal rows, linearized around the reference), else
        ``"matrices"``; ``"auto"`` picks. A ``"vectors"`` controller refuses a reference window
        whose held twists differ from those it was generated for (fallback, reason
        ``MODEL_CHANGED``).
    precision : {"double", "single"}
        ``"single"``: float tables, float arithmetic in our step and OSQP's float build
        (:mod:`qpmpc.codegen.precision`), for FPUs without doubles; the API's reals are float.
    max_iter : int, optional
        The C step's iteration cap per QP solve (``manifest["max_iter"]``); default: the
        smaller of ``solver.max_iter`` and :data:`~qpmpc.codegen.iteration_cap.EMBEDDED_MAX_ITER`.

    Returns the :class:`GeneratedProject`.
    """
    prefix = check_prefix(prefix)
    single = check_precision(precision) == "single"
    _check_controller(mpc)
    cap = resolve_max_iter(mpc.config.solver.max_iter, max_iter)
    mode, fixed = osqp_parameters.choose(mpc, duration, parameters)
    path = check_output_dir(out)
    cfg = mpc.config
    rows = set_rows(mpc, duration)
    qp = _osqp_solver(mpc, path, prefix, mode, fixed, mpc.qp_terminal_rows(rows), single)
    lay = qp.layout
    data_h, data_c, tab_info = _data_files(mpc, qp, prefix, duration, fixed, single, cap)
    subs = {
        "prefix": prefix, "PREFIX": prefix.upper(), "N": str(lay.N), "NVAR": str(lay.n),
        "NCON": str(lay.n_con), "NNZA": str(lay.Ax0.size), "NNZP": str(lay.hess_x0.size),
        "M": str(lay.m), "DT": _num(cfg.dt), "VMAX": _num(cfg.v_max), "WMAX": _num(cfg.w_max),
        "SINGLE": str(int(single)), "SCRATCH": str(_scratch(lay)), "MAX_ITER": str(cap),
        "SHARED": str(int(not lay.scaled and mode == "matrices")), "MULTI": _multi(mpc, mode),
        "SLOTS": str(int(rows > lay.m)),
    }  # fmt: skip
    tdir = template_dir() / "templates"
    files = {
        f"{prefix}.h": "step.h.in", f"{prefix}_step.c": "step.c.in",
        f"{prefix}_driver.c": "driver.c.in", "CMakeLists.txt": "CMakeLists.txt.in",
        "Makefile": "Makefile.in",
    }  # fmt: skip
    for name, tmpl in files.items():
        (path / name).write_text(_render((tdir / tmpl).read_text(), subs))
    (path / f"{prefix}_data.h").write_text(data_h)
    (path / f"{prefix}_data.c").write_text(data_c)
    if single:
        ours = (*files, f"{prefix}_data.h", f"{prefix}_data.c")
        convert_project(path, [n for n in ours if n.endswith((".c", ".h"))])
    manifest = _manifest(mpc, lay, prefix, mode, tab_info, precision)
    manifest.update(_osqp_sources(path, prefix, mode, single))
    digest = _digest(path)
    manifest["digest"] = digest
    (path / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    return GeneratedProject(path, prefix, digest, manifest)


def open_project(directory: str | os.PathLike) -> GeneratedProject:
    """The generated project in ``directory`` (from its ``qpmpc_codegen.json``); raises
    :class:`CodegenError` when there is none or it cannot be read."""
    path = Path(directory).absolute()
    try:
        manifest = json.loads((path / MANIFEST).read_text())
        prefix, digest = check_prefix(manifest["prefix"]), str(manifest["digest"])
    except FileNotFoundError:
        raise CodegenError(f"{str(path)!r} is not a generated project (no {MANIFEST})") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CodegenError(f"cannot read {str(path / MANIFEST)!r}: {exc}") from None
    return GeneratedProject(path, prefix, digest, manifest)


def copy_project(project: GeneratedProject, dest: Path) -> GeneratedProject:
    """Copy a generated project into ``dest`` (used by the build cache)."""
    shutil.copytree(project.directory, dest, dirs_exist_ok=True)
    return GeneratedProject(dest, project.prefix, project.digest, dict(project.manifest))
