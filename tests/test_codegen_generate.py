"""The generator's own outputs, without compiling: the files it writes, the macros and the
manifest against the controller's configuration and hand-counted QP sizes, the digest, the
refusals with their whole messages, and opening / copying a project (the compiled project is
checked in test_codegen.py, one compile each). Each test generates the small projects (N = 5)
it reads (see ``_Projects``)."""

from __future__ import annotations

import hashlib
import importlib
import json
import re
from pathlib import Path

import numpy as np
import pytest

from qpmpc import ConstantTwist, MPCConfig, SolverSettings, TrackingMPC
from qpmpc.codegen import CodegenError, generate
from qpmpc.codegen.generate import MANIFEST, check_output_dir, check_prefix, open_project
from qpmpc.codegen.iteration_cap import EMBEDDED_MAX_ITER

gen = importlib.import_module("qpmpc.codegen.generate")  # the module (``generate`` is the function)

N = 5
OURS = ("tg.h", "tg_step.c", "tg_driver.c", "CMakeLists.txt", "Makefile", "tg_data.h", "tg_data.c")


def _mpc(terminal="none", **kw):
    lin = kw.pop("linearization", "previous")
    cfg = MPCConfig.from_terminal(terminal, horizon=N, **kw).replace(linearization=lin)
    return TrackingMPC(cfg, ConstantTwist(0.3, 0.3), prepare_terminal=False)


#: name -> (terminal, MPCConfig keywords, generate keywords): no terminal set (RTI, paper cost),
#: the same with the LQR cost, a certified cell, the same in a fixed Ruiz scaling (only a QP
#: with terminal rows is scaled), the vectors build and single precision.
KINDS = {
    "none": ("none", {}, {}),
    "lqr-cost": ("lqr-cost", {}, {}),
    "cells": ("lqr", {}, {}),
    "scaled": ("lqr", {"solver": SolverSettings(scaling=10)}, {}),
    "vectors": ("none", {"linearization": "reference"}, {}),
    "single": ("none", {}, {"precision": "single"}),
}


class _Projects:
    """``projects[name] -> (mpc, project)``, generated on first use in this test (each test
    generates what it reads, so that mutation testing sees which test reaches which code)."""

    def __init__(self, root: Path) -> None:
        self.root, self.made = root, {}

    def __getitem__(self, name):
        if name not in self.made:
            terminal, kw, gen_kw = KINDS[name]
            mpc = _mpc(terminal, **kw)
            d = self.root / name
            self.made[name] = (mpc, generate(mpc, d, prefix="tg", duration=2.0, **gen_kw))
        return self.made[name]


@pytest.fixture
def projects(tmp_path):
    return _Projects(tmp_path)


def _defines(path: Path) -> dict[str, str]:
    """``{NAME: value}`` of every ``#define TG_NAME value`` of ``path`` (comments dropped)."""
    found = {}
    for line in path.read_text().splitlines():
        m = re.match(r"#define TG_(\w+)\s+(\S+)", line)
        if m:
            found[m.group(1)] = m.group(2)
    return found


def _sizes(m: int) -> dict:
    """The QP sizes counted by hand: states p_0..p_N (3 each), inputs (2 each), one slack with
    terminal rows; rows: dynamics (3 (N + 1)), the input box (2 N), the terminal rows and the
    slack's own bound."""
    ns = 1 if m else 0
    return {"n_var": 3 * (N + 1) + 2 * N + ns, "n_con": 3 * (N + 1) + 2 * N + m + ns}


def test_the_project_holds_our_files_rendered_and_osqp_s_export(projects):
    _, p = projects["none"]
    names = {q.name for q in p.directory.iterdir()}
    assert set(OURS) | {MANIFEST, "tg_osqp_workspace.c", "tg_osqp_workspace.h"} <= names
    assert "emosqp.c" not in names  # OSQP's own example driver and Makefile are removed
    assert "OSQP" not in (p.directory / "Makefile").read_text().split("\n", 1)[0]
    for name in OURS:
        text = (p.directory / name).read_text()
        assert not re.search(r"@[A-Za-z_]+@", text), name
    assert p.library == p.directory / "libtg.so" and p.driver == p.directory / "tg_driver"
    assert p.prefix == "tg"


@pytest.mark.parametrize("name", ["none", "cells", "scaled", "vectors", "lqr-cost"])
def test_the_macros_and_the_manifest_are_the_settings_and_the_qp_s(projects, name):
    """The size macros and the manifest against the QP counted by hand and the config; the
    step's macros against the solver settings, the linearization and the terminal ingredients
    (``_sizes``)."""
    mpc, p = projects[name]
    cfg, man = mpc.config, p.manifest
    m = man["terminal_rows"]
    assert (m > 0) == (name in ("cells", "scaled"))
    sizes = _sizes(m)
    head = _defines(p.directory / "tg.h")
    lay = mpc.qp.layout if m == mpc.qp.m else None
    assert int(head["N"]) == N == man["horizon"]
    assert int(head["NVAR"]) == sizes["n_var"] == man["n_var"]
    assert int(head["NCON"]) == sizes["n_con"] == man["n_con"]
    assert int(head["M"]) == m
    if lay is not None:  # the same QP as the controller's: its nonzeros
        assert int(head["NNZ_A"]) == lay.Ax0.size == man["nnz_A"]
        assert int(head["NNZ_HESS"]) == lay.hess_x0.size == man["nnz_hess"]
    assert float(head["DT"]) == cfg.dt == man["dt"]
    assert float(head["V_MAX"]) == cfg.v_max == man["v_max"]
    assert float(head["W_MAX"]) == cfg.w_max == man["w_max"]
    assert man["prefix"] == "tg" and man["precision"] == "double"
    assert man["linearization"] == mpc.settings.linearization
    assert man["sqp_iterations"] == mpc.settings.sqp_iterations == 1
    assert man["cold_start_iterations"] == mpc.settings.cold_start_iterations
    assert man["config"] == cfg.to_dict()
    assert man["scaled"] is (name == "scaled")
    assert man["osqp_parameters"] == ("vectors" if name == "vectors" else "matrices")
    assert man["certified_cells"] == getattr(mpc.terminal, "cells", 0)
    assert man["digest"] == p.digest
    on_disk = json.loads((p.directory / MANIFEST).read_text())
    assert on_disk == man
    s, d = mpc.config.solver, _defines(p.directory / "tg_data.h")
    nx, nu = 3 * (N + 1), 2 * N
    assert (int(d["IX_U"]), int(d["IX_S"])) == (nx, nx + nu)
    assert (int(d["IR_BOX"]), int(d["IR_TERM"]), int(d["IR_SLACK"])) == (nx, nx + nu, nx + nu + m)
    assert float(d["PENALTY"]) == mpc.config.terminal_penalty
    assert int(d["SCALED"]) == (name == "scaled")
    if name != "scaled":
        assert float(d["UNSCALE_OBJ"]) == 1.0
    for key, val in {
        "EPS_ABS": s.eps_abs,
        "EPS_REL": s.eps_rel,
        "BOX_TOL": s.box_tolerance,
        "SLACK_TOL": s.slack_tolerance,
        "STEP_TOL": s.step_tolerance,
        "MAX_ITER_RESIDUAL": s.max_iter_residual,
        "RHO": s.rho,
    }.items():
        assert float(d[key]) == val, key
    # The build's cap: the configured one, at most the derived embedded default (96).
    cap = min(s.max_iter, EMBEDDED_MAX_ITER)
    assert p.manifest["max_iter"] == cap
    ints = {
        "MAX_ITER": cap,
        "CHECK_TERMINATION": s.check_termination,
        "FIRST_CHECK": s.first_check,
        "ACCEPT_INACCURATE": int(bool(s.accept_inaccurate)),
        "ACCEPT_MAX_ITER": int(bool(s.accept_max_iter)),
        "WARM_START": int(bool(s.warm_start)),
        "LIN_PREVIOUS": int(name != "vectors"),
        "SQP_ITERATIONS": 1,
        "COLD_START_ITERATIONS": mpc.settings.cold_start_iterations,
        "TERM_COST_LQR": int(name in ("cells", "scaled", "lqr-cost")),
        "VECTORS": int(name == "vectors"),
        "TERM_MODE": {"cells": 2, "scaled": 2, "lqr-cost": 1}.get(name, 0),
    }
    for key, val in ints.items():
        assert int(d[key]) == val, key
    assert float(d["TWIST_REUSE_TOL"]) == 1e-12 and float(d["SERIES_BELOW"]) == 1e-2
    assert float(d["FLQR_RES"]) == 1e-3  # the fallback law's LQR table (mpc.safe.lqr)
    assert float(d["DARE_RES"]) == 1e-4  # the terminal cost's table
    if name in ("cells", "scaled"):
        prm, term = mpc.terminal.params, mpc.terminal
        assert float(d["SET_V_MIN"]) == prm.v_min and int(d["SET_MAX_LEVEL"]) == prm.max_level
        assert float(d["SET_V_LOG_STEP"]) == prm.v_log_step
        assert float(d["SET_W_STEP_REL"]) == prm.w_step_rel
        assert float(d["ACTIVATE_BELOW"]) == term.activate_below == 0.5
        assert float(d["DEACTIVATE_ABOVE"]) == term.deactivate_above == 2.0
    else:
        assert "SET_V_MIN" not in d and "ACTIVATE_BELOW" not in d


def test_the_terminal_tables_of_the_manifest(projects):
    """The table counts against the run's twists: one constant twist (0.3, 0.3) over 2 s, so
    one certified cell holds one set; the fallback law's LQR table one twist."""
    mpc, p = projects["cells"]
    man = p.manifest
    assert (man["terminal_mode"], man["terminal_twists"]) == ("certified-cells", "reference")
    cs = mpc.terminal.cache.lookup(0.3, 0.3)
    # Slot rows: at most terminal_slots (4) of the set's rows in the QP (docs/terminal.md).
    assert cs is not None and man["terminal_rows"] == min(4, len(cs.h)) < len(cs.h)
    assert gen.terminal_rows(mpc, 2.0) == 4 and gen.set_rows(mpc, 2.0) == len(cs.h)
    assert (man["terminal_sets"], man["terminal_cells"]) == (1, 1)
    assert man["dare_table"] == 1 and man["fallback_lqr_table"] == 1  # the DARE slot unused
    assert man["twists_tabulated"] == len(gen.tables.twist_grid(mpc, 2.0)) > 1
    assert man["table_bytes"]["Ax0"] == 8 * man["nnz_A"]  # doubles
    single = projects["single"][1].manifest
    assert single["table_bytes"]["Ax0"] == 4 * single["nnz_A"]  # floats
    for name, mode in (("none", "cost"), ("lqr-cost", "cost-dare-table")):
        man = projects[name][1].manifest
        assert (man["terminal_mode"], man["terminal_sets"], man["terminal_cells"]) == (mode, 0, 0)
        assert gen.terminal_rows(projects[name][0], 2.0) == 0
    assert projects["lqr-cost"][1].manifest["dare_table"] == 1  # the one twist of the run


def test_a_grid_build_tabulates_the_whole_grid(fresh_terminal_sets, monkeypatch, tmp_path):
    """A coarse grid (the cheap one of test_terminal_grid.py, ~3 s to build): every final
    cell of w >= 0 and its sets, the LQR grid's nodes as the fallback table, no DARE table, the
    grid's macros and the terminal rows of its largest set."""
    import dataclasses

    import qpmpc.terminal.grid_provider as gp
    from qpmpc.terminal.grid_layout import GridParams

    cheap = GridParams(
        v_min_frac=0.3, row_step=1.6, col_step=2.0, max_level=1, lqr_v_nodes=6, lqr_w_nodes=5
    )
    sets = dataclasses.replace(
        gp.GRID_SET_PARAMS,
        search_interior=100,
        search_boundary=100,
        search_evals=20,
        polish_evals=10,
        final_interior=800,
        final_boundary=500,
    )
    monkeypatch.setattr(gp, "GRID_SET_PARAMS", sets)
    monkeypatch.setattr(gp, "GridParams", lambda: cheap)
    mpc = _mpc("lqr", terminal_twists="grid")
    p = generate(mpc, tmp_path / "grid", prefix="tg", duration=2.0)
    man, grid = p.manifest, mpc.terminal.grid
    # mirror-symmetric weights: the tables hold the cells of w >= 0 only (the C mirrors them)
    assert grid.mirrored
    final = [(k, c, cs) for k, c, cs in grid.final_cells() if c.w_lo > -1e-6]
    with_set = [cs for _, _, cs in final if cs is not None]
    assert len(final) == len(grid.final_cells()) // 2
    assert (man["terminal_mode"], man["terminal_twists"]) == ("certified-grid", "grid")
    assert man["terminal_cells"] == len(final) > 0
    assert man["terminal_sets"] == len({id(cs) for cs in with_set}) > 1
    assert man["fallback_lqr_table"] == 6 * 5 and man["dare_table"] == 0
    rows = max(len(cs.h) for cs in with_set)
    assert man["terminal_rows"] == min(4, rows) == gen.terminal_rows(mpc, 2.0) == mpc.qp.m
    assert gen.set_rows(mpc, 2.0) == rows > 4  # slot rows (docs/terminal.md)
    d = _defines(p.directory / "tg_data.h")
    assert int(d["TERM_MODE"]) == 3 and int(d["GRID_N_SETS"]) == man["terminal_sets"]
    assert (int(d["LQR_NV"]), int(d["LQR_NW"])) == (6, 5)
    assert float(d["ACTIVATE_BELOW"]) == 0.5 and float(d["DEACTIVATE_ABOVE"]) == 2.0
    assert float(d["FLQR_RES"]) == 0.0 and float(d["DARE_RES"]) == 0.0
    assert "SET_V_MIN" not in d  # the reference cells' lookup is not emitted
    mpc.safe.lqr = gen.tables.LQRCache(0.1, mpc.config.Q, mpc.config.P)
    with pytest.raises(
        CodegenError, match="^the fallback law of a grid controller must use its LQR grid$"
    ):
        generate(mpc, tmp_path / "other", prefix="tg", duration=2.0)


def test_the_generated_data_defines_what_its_header_declares(projects):
    """Every ``extern const T tg_NAME[n];`` of ``tg_data.h`` is defined in ``tg_data.c`` with
    the same type and size (the prefix reaches both files)."""
    for name in ("none", "cells"):
        p = projects[name][1]
        head = (p.directory / "tg_data.h").read_text()
        src = (p.directory / "tg_data.c").read_text()
        decl = re.findall(r"extern const (\w+) (tg_\w+)\[(\d+)\];", head)
        assert len(decl) > 10, name
        for typ, sym, n in decl:
            assert re.search(rf"const {typ} {sym}\[{n}\] = ", src), (name, sym)
        assert "None" not in src and "None" not in head


def test_the_scratch_buffer_is_the_largest_use(projects):
    """``_scratch``'s docstring: x, y of the warm start (n + n_con); scaled, also q, l, u
    (n + 2 n_con) and P, A (their nonzeros)."""
    for name in ("none", "scaled"):
        mpc, p = projects[name]
        man = p.manifest
        n, nc = man["n_var"], man["n_con"]
        want = n + nc
        if name == "scaled":
            want = max(want, n + 2 * nc, man["nnz_hess"] + man["nnz_A"])
            assert want > n + nc
        step = (p.directory / "tg_step.c").read_text() + (p.directory / "tg.h").read_text()
        assert f"[{want}]" in step, name


def test_the_osqp_export_carries_the_solver_settings_and_the_manifest_its_counts(tmp_path):
    """OSQP's settings struct holds the controller's rho and iteration cap (not OSQP's
    defaults); the manifest counts the renamed symbols and constant arrays, is written as
    indented JSON, and the default prefix is ``qpmpc``."""
    st = SolverSettings(rho=0.37, max_iter=123, accept_max_iter=True)
    mpc = _mpc(solver=st)
    p = generate(mpc, tmp_path / "p", duration=2.0)
    assert p.prefix == "qpmpc" == p.manifest["prefix"] and (p.directory / "qpmpc.h").is_file()
    ws = (p.directory / "qpmpc_osqp_workspace.c").read_text()
    struct = ws[ws.index("OSQPSettings qpmpc_osqp_settings = {") :].split("};", 1)[0]
    assert "(OSQPFloat)0.36999999999999999556," in struct and "\n  123,\n" in struct
    assert _defines_of(p.directory / "qpmpc_data.h", "QPMPC")["ACCEPT_MAX_ITER"] == "1"
    man = p.manifest
    assert man["osqp_symbols_prefixed"] > 10 and man["osqp_const_arrays"] > 0
    assert (p.directory / MANIFEST).read_text() == json.dumps(man, indent=2) + "\n"


def _defines_of(path: Path, prefix: str) -> dict[str, str]:
    return {
        m.group(1): m.group(2)
        for m in re.finditer(rf"#define {prefix}_(\w+)\s+(\S+)", path.read_text())
    }


def test_single_precision_is_recorded_and_applied(projects):
    p = projects["single"][1]
    assert p.manifest["precision"] == "single"
    assert _defines(p.directory / "tg.h")["PRECISION_SINGLE"] == "1"
    assert _defines(projects["none"][1].directory / "tg.h")["PRECISION_SINGLE"] == "0"
    for name in ("tg_data.c", "tg_data.h", "tg.h", "tg_step.c"):
        assert "double" not in (p.directory / name).read_text(), name
    assert "OSQP_USE_FLOAT" in (p.directory / "osqp_configure.h").read_text()
    assert "OSQP_USE_FLOAT" not in (projects["none"][1].directory / "osqp_configure.h").read_text()
    assert "double" in (projects["none"][1].directory / "tg_data.c").read_text()
    assert p.digest != projects["none"][1].digest


def _hand_digest(directory: Path) -> str:
    """The digest as its docstring states it: sha256 over the sorted files (path, NUL, bytes
    with OSQP's timestamp line cut, NUL), without the manifest, objects, libraries, drivers."""
    h = hashlib.sha256()
    for p in sorted(directory.rglob("*")):
        rel = str(p.relative_to(directory))
        skip = p.name == MANIFEST or p.suffix in (".o", ".so", ".a") or p.name.endswith("_driver")
        if p.is_file() and not skip and p.name != "emosqp":
            text = re.sub(rb"autogenerated by OSQP on [^\n]*", b"", p.read_bytes())
            h.update(rel.encode() + b"\0" + text + b"\0")
    return h.hexdigest()


def test_the_digest_covers_the_sources_only_and_ignores_osqp_s_timestamp(projects, tmp_path):
    _, p = projects["none"]
    assert p.digest == _hand_digest(p.directory)
    again = generate(projects["none"][0], tmp_path / "again", prefix="tg", duration=2.0)
    assert again.digest == p.digest  # another directory, another second: the same project
    d = again.directory
    ws = d / "tg_osqp_workspace.c"
    ws.write_text(ws.read_text().replace("autogenerated by OSQP on", "autogenerated by OSQP on X"))
    for junk in ("tg_step.o", "libtg.so", "libtg.a", "tg_driver", "emosqp"):
        (d / junk).write_bytes(b"binary")
    (d / MANIFEST).write_text("{}")
    assert gen._digest(d) == p.digest
    (d / "src" / "extra.c").write_text("int x;\n")
    assert gen._digest(d) != p.digest == _hand_digest(p.directory)
    (d / "src" / "extra.c").unlink()
    step = d / "tg_step.c"
    step.write_text(step.read_text() + " ")
    assert gen._digest(d) != p.digest
    # the digest names the files: the same bytes under another name differ
    step.write_text(step.read_text()[:-1])
    step.rename(d / "tg_step2.c")
    assert gen._digest(d) != p.digest


@pytest.mark.parametrize(
    "prefix", ["a", "_", "A_1", "x" * 40, "ctrl2", "Osqp", "mainloop", "int8", "None_"]
)
def test_a_c_identifier_of_up_to_40_characters_is_a_prefix(prefix):
    assert check_prefix(prefix) == prefix


@pytest.mark.parametrize(
    "prefix",
    ["1abc", "a-b", "", "x" * 41, "a b", "a\n", "int", "osqp", "main", "_Bool", "while", 3, None],
)
def test_a_prefix_that_is_not_a_usable_c_identifier_is_refused_with_the_rule(prefix):
    msg = (
        "prefix must be a C identifier of at most 40 characters (letters, digits, '_', "
        f"not starting with a digit, not a C keyword), got {prefix!r}"
    )
    with pytest.raises(CodegenError, match=f"^{re.escape(msg)}$"):
        check_prefix(prefix)


@pytest.mark.parametrize("word", ["class", "None", "lambda", "def"])
def test_a_python_keyword_is_refused_as_a_prefix(word):
    with pytest.raises(CodegenError, match=f"^prefix {word!r} is a reserved word$"):
        check_prefix(word)


def test_the_output_directory_is_created_and_must_be_a_writable_directory(tmp_path):
    made = check_output_dir(tmp_path / "a" / "b")
    assert made == (tmp_path / "a" / "b").absolute() and made.is_dir()
    assert list(made.iterdir()) == []  # the write probe is removed
    rel = check_output_dir(Path("rel-out").relative_to("."))
    assert rel.is_absolute() and rel == Path.cwd() / "rel-out"
    rel.rmdir()
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(CodegenError, match=f"^cannot write into output directory {str(blocker)!r}"):
        check_output_dir(blocker)
    with pytest.raises(CodegenError, match="^cannot write into output directory "):
        check_output_dir(blocker / "sub")


def test_bad_input_is_refused_before_anything_is_written(tmp_path):
    mpc = _mpc()
    for kw in ({"prefix": "9x"}, {"precision": "half"}, {"parameters": "all"}):
        with pytest.raises(CodegenError):
            generate(mpc, tmp_path / "out", duration=2.0, **kw)
        assert not (tmp_path / "out").exists(), kw
    with pytest.raises(CodegenError, match="^need a TrackingMPC, got str$"):
        generate("mpc", tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        (
            {"terminal": "paper"},
            "terminal_set 'paper' is not supported in C (use 'lqr' or 'none')",
        ),
        (
            {"relinearization": "zoh"},
            "the generated controller supports relinearization='exact' only (the ZOH of the "
            "frozen linearization needs a matrix exponential), got 'zoh'",
        ),
        (
            {"solver": SolverSettings(rescue="clarabel")},
            "SolverSettings(rescue='clarabel') has no C counterpart (the generated step uses "
            "OSQP only); generate with rescue=None",
        ),
    ],
)
def test_a_controller_without_a_c_counterpart_is_refused_with_the_reason(kw, msg, tmp_path):
    kw = dict(kw)
    terminal = kw.pop("terminal", "none")
    cfg = MPCConfig.from_terminal(terminal, horizon=N, **kw)
    mpc = TrackingMPC(cfg, ConstantTwist(0.3, 0.3), prepare_terminal=False)
    with pytest.raises(CodegenError, match=f"^{re.escape(msg)}$"):
        generate(mpc, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_zoh_is_accepted_where_no_relinearization_uses_it(tmp_path):
    """``relinearization="zoh"`` only matters for RTI or SQP: around the reference with one QP
    it generates."""
    cfg = MPCConfig.from_terminal("none", horizon=N, relinearization="zoh")
    cfg = cfg.replace(linearization="reference")
    mpc = TrackingMPC(cfg, ConstantTwist(0.3, 0.3), prepare_terminal=False)
    assert generate(mpc, tmp_path / "p", prefix="z", duration=1.0).manifest["horizon"] == N


def test_the_templates_are_found_in_the_package_data_or_the_install_is_named_broken(
    monkeypatch, tmp_path
):
    assert (gen.template_dir() / "templates" / "step.c.in").is_file()

    def missing(name):
        raise ModuleNotFoundError(name)

    monkeypatch.setattr(gen.resources, "files", missing)
    msg = (
        "qpmpc._codegen_data (the C templates) is not installed: reinstall qpmpc "
        "(pip install -e . in a checkout)"
    )
    with pytest.raises(CodegenError, match=f"^{re.escape(msg)}$"):
        gen.template_dir()
    monkeypatch.setattr(gen.resources, "files", lambda name: tmp_path)
    msg = f"C templates not found in {tmp_path} (qpmpc._codegen_data): broken install"
    with pytest.raises(CodegenError, match=f"^{re.escape(msg)}$"):
        gen.template_dir()
    (tmp_path / "templates").mkdir()
    assert gen.template_dir() == tmp_path


def test_a_template_field_left_unfilled_is_refused():
    assert gen._render("a @x@ b @x@", {"x": "1"}) == "a 1 b 1"
    with pytest.raises(CodegenError, match=r"^unfilled template fields \['@Y_B@', '@z@'\]$"):
        gen._render("@x@ @z@ @Y_B@ @z@", {"x": "1"})


def test_a_project_opens_and_copies_from_its_manifest(projects, tmp_path):
    _, p = projects["none"]
    back = open_project(p.directory)
    assert (back.directory, back.prefix, back.digest, back.manifest) == (
        p.directory,
        "tg",
        p.digest,
        p.manifest,
    )
    copy = gen.copy_project(p, tmp_path / "copy")
    assert copy.directory == tmp_path / "copy" and copy.prefix == "tg"
    assert copy.digest == p.digest == gen._digest(copy.directory)
    assert copy.manifest == p.manifest and copy.manifest is not p.manifest
    gen.copy_project(p, tmp_path / "copy")  # into an existing copy: no error


def test_opening_something_that_is_not_a_project_says_what_is_wrong(tmp_path):
    d = tmp_path / "p"
    d.mkdir()
    with pytest.raises(CodegenError, match=f"^{re.escape(repr(str(d)))} is not a generated "):
        open_project(d)
    for text, why in (
        ("{", "Expecting"),
        ('{"prefix": "tg"}', "'digest'"),
        ('{"prefix": "9x", "digest": "0"}', "prefix must be"),
        ("[1]", "list indices"),
    ):
        (d / MANIFEST).write_text(text)
        with pytest.raises(
            CodegenError, match=f"^cannot read {re.escape(repr(str(d / MANIFEST)))}: .*{why}"
        ):
            open_project(d)
    (d / MANIFEST).write_text('{"prefix": "tg", "digest": 12}')
    assert open_project(d).digest == "12" and open_project(d).manifest["digest"] == 12
    assert np.isscalar(open_project(d).digest)
