"""The generated C as an embedded engineer takes it: OSQP's symbols carry the prefix (two builds,
a "vectors" and a "matrices" one, link into one program and both equal Python), the step is
right under -ffast-math (bad input still detected), the header's status codes are OSQP's,
``plan()`` reports "no plan" before the first optimum, and a run after ``reset()`` equals the
first bit for bit. Projects are generated and compiled once per module (N = 8: the properties do
not depend on the horizon)."""

from __future__ import annotations

import ctypes
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from codegen_replay import replay

from qpmpc import ConstantTwist, Lemniscate, MPCConfig, TrackingMPC, simulate
from qpmpc.codegen import CodegenError, build, generate, load
from qpmpc.codegen.build import compiler
from qpmpc.codegen.driver import read_log, run_driver, write_reference_bin
from qpmpc.codegen.osqp_rename import global_names, osqp_globals

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")

N = 8
CIRCLE, FIG8 = ConstantTwist(0.3, 0.3), Lemniscate(period=30.0, peak_speed=0.4)
POSE_C, POSE_F = (-0.3, -0.3, -0.5), (-0.2, 0.2, 0.3)


def _project(tmp_path_factory, name, terminal, reference, lin="reference"):
    cfg = MPCConfig.from_terminal(terminal, horizon=N, linearization=lin)
    mpc = TrackingMPC(cfg.replace(linearization=lin), reference, prepare_terminal=False)
    proj = generate(mpc, tmp_path_factory.mktemp(name), prefix=name, duration=20.0)
    build(proj, driver=True)
    return cfg, proj


@pytest.fixture(scope="module")
def vec(tmp_path_factory):
    """Circle without terminal set: OSQP's "vectors" mode (embedded mode 1)."""
    cfg, proj = _project(tmp_path_factory, "vec", "none", CIRCLE)
    assert proj.manifest["osqp_parameters"] == "vectors"
    return cfg, proj


@pytest.fixture(scope="module")
def mat(tmp_path_factory):
    """figure8 with the certified terminal set: "matrices" (embedded mode 2)."""
    cfg, proj = _project(tmp_path_factory, "mat", "lqr", FIG8)
    assert proj.manifest["osqp_parameters"] == "matrices"
    return cfg, proj


def _defined_globals(objs) -> set[str]:
    res = subprocess.run(
        ["nm", "-g", "--defined-only", *map(str, objs)], capture_output=True, text=True, check=True
    )
    return {ln.split()[-1] for ln in res.stdout.splitlines() if len(ln.split()) == 3}


# ---------------------------------------------------------------- prefixed OSQP symbols
def test_the_symbol_reader_finds_definitions_not_declarations():
    src = """
    #include "x.h"
    static int hidden(void) { return 0; }
    typedef struct { int a; } T;
    struct S { int (*fn)(int); };
    extern int elsewhere(int);
    int proto(int a, int b);
    const char *TABLE[] = { "a{", "b" };  /* { in a string */
    int counter = 3, other;
    OSQPInt osqp_solve(OSQPSolver *solver) { if (x) { return 1; } return 0; }
    void multi_line(int a,
                    int b)
    {
    }
    """
    assert global_names(src) == ["TABLE", "counter", "osqp_solve", "multi_line"]


@pytest.mark.skipif(shutil.which("nm") is None, reason="nm not installed")
@pytest.mark.parametrize("which", ["vec", "mat"])
def test_every_global_symbol_of_the_library_carries_the_prefix(which, request):
    """The compiled objects define no global symbol without the prefix, and every one OSQP
    defines was found by reading the sources."""
    cfg, proj = request.getfixturevalue(which)
    objs = sorted((proj.directory / "build").glob("*.o"))
    defined = _defined_globals(objs)
    assert defined and all(s.startswith(f"{proj.prefix}_") for s in defined), sorted(
        s for s in defined if not s.startswith(f"{proj.prefix}_")
    )[:10]
    renamed = {f"{proj.prefix}_{n}" for n in osqp_globals(proj.directory)}
    osqp_objs = [o for o in objs if not o.name.startswith(proj.prefix)]
    assert _defined_globals(osqp_objs) <= renamed
    assert proj.manifest["osqp_symbols_prefixed"] == len(renamed)


_TWO = r"""
/* Two generated controllers in one program, stepped in turn on their own robots; each writes
   the driver's per-step log (t, pose, v, w, status, iterations, fallback, reason, source). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "vec.h"
#include "mat.h"

static double ref_v[400 * 5], ref_m[400 * 5];
static vec_workspace wv;
static mat_workspace wm;

static int load(const char *path, double *rows) {
    FILE *f = fopen(path, "rb");
    int k = 0;
    if (!f || fread(&k, sizeof k, 1, f) != 1 || k > 400 ||
        fread(rows, sizeof(double) * 5, (size_t)k, f) != (size_t)k) return -1;
    fclose(f);
    return k;
}

static void plant(double q[3], const double u[2], double dt) {
    double phi = u[1] * dt, s1 = 1.0, c1 = 0.5 * phi;
    if (fabs(phi) >= 1e-8) { s1 = sin(phi) / phi; c1 = (1.0 - cos(phi)) / phi; }
    {
        double dx = u[0] * dt * s1, dy = u[0] * dt * c1, c = cos(q[2]), s = sin(q[2]);
        q[0] += c * dx - s * dy;
        q[1] += s * dx + c * dy;
        q[2] += phi;
    }
}

static void log_row(FILE *f, double t, const double q[3], const double u[2], int st, int it,
                    int fb, int re, int so) {
    double row[11] = {t, q[0], q[1], q[2], u[0], u[1], st, it, fb, re, so};
    fwrite(row, sizeof(double), 11, f);
}

int main(int argc, char **argv) {
    double qv[3], qm[3], u[2];
    int k, steps = atoi(argv[3]);
    vec_info iv;
    mat_info im;
    FILE *lv, *lm;
    if (argc != 6) return 2;
    lv = fopen(argv[4], "wb");
    lm = fopen(argv[5], "wb");
    if (load(argv[1], ref_v) < steps + VEC_N + 1 || load(argv[2], ref_m) < steps + MAT_N + 1)
        return 2;
    qv[0] = -0.3; qv[1] = -0.3; qv[2] = -0.5;
    qm[0] = -0.2; qm[1] = 0.2; qm[2] = 0.3;
    vec_init(&wv);
    mat_init(&wm);
    for (k = 0; k < steps; k++) {
        double t = k * VEC_DT;
        vec_step(&wv, t, qv, ref_v + 5 * k, u, &iv);
        log_row(lv, t, qv, u, iv.status_val, iv.iterations, iv.fallback, iv.fallback_reason,
                iv.fallback_source);
        plant(qv, u, VEC_DT);
        mat_step(&wm, t, qm, ref_m + 5 * k, u, &im);
        log_row(lm, t, qm, u, im.status_val, im.iterations, im.fallback, im.fallback_reason,
                im.fallback_source);
        plant(qm, u, MAT_DT);
    }
    fclose(lv);
    fclose(lm);
    return 0;
}
"""


def test_a_vectors_and_a_matrices_build_link_into_one_program_and_both_run(vec, mat, tmp_path):
    """The issue's crash: two builds in one program called each other's OSQP functions. With
    the prefixed symbols they link (static libraries, no -Bsymbolic) and each equals Python."""
    (cfg_v, pv), (cfg_m, pm) = vec, mat
    steps = 200
    src = tmp_path / "two.c"
    src.write_text(_TWO)
    objs = [str(o) for p in (pv, pm) for o in sorted((p.directory / "build").glob("*.o"))]
    exe = tmp_path / "two"
    cmd = [
        compiler(),
        "-std=c99",
        "-O2",
        "-Wall",
        "-Wextra",
        "-Werror",
        "-I",
        str(pv.directory),
        "-I",
        str(pm.directory),
        str(src),
        *objs,
        "-o",
        str(exe),
        "-lm",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    rv = write_reference_bin(CIRCLE, cfg_v.dt, steps + N + 1, tmp_path / "v.bin")
    rm = write_reference_bin(FIG8, cfg_m.dt, steps + N + 1, tmp_path / "m.bin")
    lv, lm = tmp_path / "v.log", tmp_path / "m.log"
    run = subprocess.run(
        [str(exe), str(rv), str(rm), str(steps), str(lv), str(lm)], capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr
    for cfg, proj, ref_bin, log in ((cfg_v, pv, rv, lv), (cfg_m, pm, rm, lm)):
        rec = read_log(np.fromfile(log, dtype="<f8").reshape(-1, 11))
        assert len(rec["t"]) == steps and not rec["fallback"].any()  # a clean run
        rows = np.fromfile(ref_bin, dtype="<f8", offset=4).reshape(-1, 5)
        replay(
            cfg,
            rows,
            rec["t"],
            rec["pose"],
            rec["command"],
            rec["iterations"],
            atol=1e-9,
            terminal_rows=proj.manifest["terminal_rows"],
        )


# ---------------------------------------------------------------- -ffast-math
@pytest.fixture(scope="module")
def fast(mat, tmp_path_factory):
    """The figure8 driver built with -ffast-math (controller, OSQP and driver), and a plain one."""
    cfg, proj = mat
    d = tmp_path_factory.mktemp("fast")
    exe = build(proj, driver=True, extra_flags=("-ffast-math",), output=d / "drv_fast")
    ref_bin = write_reference_bin(FIG8, cfg.dt, 600 + N + 1, d / "r.bin")
    return cfg, proj, exe, ref_bin, d


def test_fast_math_step_still_refuses_bad_input_and_tracks(fast):
    """Under -ffast-math isfinite() and x != x fold to constants; the step's checks read bit
    patterns, so a NaN or infinite pose and a NaN or infinite reference entry still get the
    bad-input fallback, and the faults in between (teleport, a solve capped at one iteration)
    and the clean steps behave as in the IEEE build."""
    cfg, proj, exe, ref_bin, d = fast
    steps, every = 600, 7
    runs = {}
    for name, drv in (("fast", exe), ("ieee", proj.driver)):
        runs[name] = run_driver(
            drv, ref_bin, steps, POSE_F, fault_every=every, log=d / f"{name}.log"
        )
        assert runs[name]["returncode"] == 0 and runs[name]["out_of_U"] == 0
    for r in runs.values():
        log = r["log"]
        k = np.arange(steps)
        kind = np.where(k % every == every - 1, (k // every) % 5, -1)
        assert np.all(log["fallback_reason"][kind == 0] == 4)  # NaN pose: BAD_POSE
        assert np.all(log["fallback_reason"][kind == 1] == 4)  # infinite pose
        assert np.all(log["fallback_reason"][kind == 3] == 5)  # NaN / inf in the window
        assert np.all(log["status_val"][np.isin(kind, (0, 1, 3))] == 0)  # no solve
        assert np.all(np.isfinite(log["command"]))
        assert r["faults"] == np.count_nonzero(kind >= 0)
    fast_log, ieee_log = runs["fast"]["log"], runs["ieee"]["log"]
    np.testing.assert_array_equal(fast_log["fallback"], ieee_log["fallback"])
    # Reassociated sums change the rounding, not the controller: commands within OSQP's
    # tolerance scale, the robot where the IEEE build's is.
    np.testing.assert_allclose(fast_log["command"], ieee_log["command"], rtol=0, atol=1e-3)
    np.testing.assert_allclose(runs["fast"]["final"], runs["ieee"]["final"], atol=1e-3)


# ---------------------------------------------------------------- loose ends
def _inc(proj) -> list[str]:
    d = proj.directory
    return ["-I", str(d / "inc" / "public"), "-I", str(d / "inc" / "private"), "-I", str(d)]


def test_header_status_codes_are_osqps(vec):
    """The header's PREFIX_OSQP_* values are OSQP's constants (osqp's Python module), and the
    step refuses to compile against an OSQP whose codes differ."""
    from osqp import SolverStatus

    _, proj = vec
    header = (proj.directory / "vec.h").read_text()
    codes = dict(re.findall(r"VEC_OSQP_([A-Z_]+) = (\d+)", header))
    assert len(codes) == 12
    for name, value in codes.items():
        if name != "NO_SOLVE":
            assert SolverStatus[f"OSQP_{name}"].value == int(value), name
    assert {f"OSQP_{n}" for n in codes} - {"OSQP_NO_SOLVE"} == {s.name for s in SolverStatus}
    assert "-2 = max iter" not in header and "-2 max iter" not in header
    bad = proj.directory / "vec_bad.h"
    bad.write_text(header.replace("VEC_OSQP_MAX_ITER_REACHED = 7", "VEC_OSQP_MAX_ITER_REACHED = 8"))
    step = (
        (proj.directory / "vec_step.c")
        .read_text()
        .replace('#include "vec.h"', '#include "vec_bad.h"')
    )
    (proj.directory / "vec_step_bad.c").write_text(step)
    cmd = [
        compiler(),
        "-std=c99",
        "-fsyntax-only",
        *_inc(proj),
        str(proj.directory / "vec_step_bad.c"),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode != 0 and "status_codes_match" in res.stderr


def _plan(gen) -> int:
    u = np.empty((gen.horizon, 2))
    x = np.empty((gen.horizon + 1, 3))
    u[:], x[:] = 7.0, 7.0
    rc = gen._c_plan(
        gen._work, u.ctypes.data_as(ctypes.c_void_p), x.ctypes.data_as(ctypes.c_void_p)
    )
    if rc != 0:  # nothing written
        assert np.all(u == 7.0) and np.all(x == 7.0)
    return rc


def test_plan_reports_no_plan_before_the_first_optimum(mat):
    cfg, proj = mat
    gen = load(proj, cfg, FIG8)
    assert _plan(gen) == 1  # after init
    gen._c_step(
        gen._work, 0.0, (ctypes.c_double * 3)(np.nan, 0, 0), gen._ref_p, gen._cmd_p, gen._info_p
    )
    assert gen._info.fallback_reason == 4 and _plan(gen) == 1  # a bad pose makes no plan
    res = gen.step(POSE_F, 0.0)
    assert not res.fallback and _plan(gen) == 0
    gen.reset()
    assert _plan(gen) == 1


@pytest.fixture(scope="module")
def rti(tmp_path_factory):
    return _project(tmp_path_factory, "rti", "lqr", FIG8, lin="previous")


def test_plan_after_a_failed_solve_is_still_the_last_optimum(rti):
    """The warm start lives in OSQP's solution, which a failed solve overwrites: the plan's
    states are kept apart, so ``plan()`` still returns the last optimum's, bit for bit."""
    cfg, proj = rti
    gen = load(proj, cfg, FIG8)
    res = gen.step(POSE_F, 0.0)
    assert not res.fallback
    u0, x0 = res.predicted_inputs.copy(), res.predicted_states.copy()
    gen.set_max_iter(1)
    res = gen.step((0.8, -0.6, 2.0), cfg.dt)  # a teleport: one iteration cannot solve it
    assert res.fallback and res.solver_status != "solved"
    u, x = np.empty((gen.horizon, 2)), np.empty((gen.horizon + 1, 3))
    ptr = ctypes.c_void_p
    assert gen._c_plan(gen._work, u.ctypes.data_as(ptr), x.ctypes.data_as(ptr)) == 0
    np.testing.assert_array_equal(u, u0)
    np.testing.assert_array_equal(x, x0)


@pytest.mark.parametrize("which", ["vec", "mat", "rti"])
def test_a_second_run_after_reset_equals_the_first_bit_for_bit(which, request):
    """reset() puts OSQP's iterate, rho and factorization and our copy of the QP back as
    exported: the second run's commands, iterations and costs are the first run's exactly
    (before, the iterate of the previous run's last solve seeded the first solve)."""
    cfg, proj = request.getfixturevalue(which)
    ref, pose = (CIRCLE, POSE_C) if which == "vec" else (FIG8, POSE_F)
    gen = load(proj, cfg, ref)
    a = simulate(gen, pose0=pose, duration=8.0)
    b = simulate(gen, pose0=pose, duration=8.0)  # simulate resets the controller first
    np.testing.assert_array_equal(a.command, b.command)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    # A run from elsewhere in between, then the same run again: still identical.
    simulate(gen, pose0=(1.0, -1.0, 2.0), duration=3.0)
    c = simulate(gen, pose0=pose, duration=8.0)
    np.testing.assert_array_equal(a.command, c.command)


def test_timing_needs_a_clock(vec):
    """Without a clock (set_clock(NULL), as on bare metal by default) timing stays off."""
    cfg, proj = vec
    gen = load(proj, cfg, CIRCLE)
    lib = gen._lib
    set_timing = lib.vec_set_timing
    assert set_timing(gen._work, 1) == 1  # the POSIX clock of this host
    lib.vec_set_clock(gen._work, None)
    assert set_timing(gen._work, 1) == 0
    res = gen.step(POSE_C, 0.0)
    assert not res.fallback


def test_bare_metal_sources_need_no_posix(vec, tmp_path):
    """With the POSIX clock off the step compiles as strict C99 without any POSIX header
    (clock_gettime, timespec): what a bare-metal toolchain sees."""
    _, proj = vec
    cmd = [
        compiler(),
        "-std=c99",
        "-pedantic",
        "-Wall",
        "-Wextra",
        "-Werror",
        "-DVEC_POSIX_CLOCK=0",
        "-fsyntax-only",
        *_inc(proj),
        str(proj.directory / "vec_step.c"),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    text = (proj.directory / "vec_step.c").read_text()
    assert re.search(r"#if VEC_POSIX_CLOCK\n#include <time.h>", text)


def test_prefix_clash_with_generated_names_is_refused(vec, tmp_path):
    """A prefixed OSQP name that would equal one of ours is refused, never silently shadowed."""
    from qpmpc.codegen.osqp_rename import prefix_osqp_symbols

    _, proj = vec
    d = tmp_path / "p"
    shutil.copytree(proj.directory, d, ignore=shutil.ignore_patterns("build*", "*.so", "*_driver"))
    (d / "vec_extra.c").write_text("int vec_osqp_solve;\n")
    with pytest.raises(CodegenError, match="clash"):
        prefix_osqp_symbols(Path(d), "vec")


@pytest.mark.skipif(shutil.which("nm") is None, reason="nm not installed")
@pytest.mark.parametrize("which", ["vec", "mat"])
def test_the_solver_structure_is_read_only_data(which, request):
    """The arrays OSQP only reads (sparsity patterns, KKT maps, elimination tree, permutation;
    in "vectors" mode also the fixed factorization) sit in read-only data, so on a
    microcontroller they stay in flash; every run of this suite would fault on a write."""
    from qpmpc.codegen.osqp_const import FIXED_MODEL, STRUCTURE

    cfg, proj = request.getfixturevalue(which)
    obj = proj.directory / "build" / f"{proj.prefix}_osqp_workspace.o"
    res = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True)
    kinds = {ln.split()[-1]: ln.split()[-2] for ln in res.stdout.splitlines()}
    expect = STRUCTURE + (FIXED_MODEL if which == "vec" else ())
    ro = [n for n in expect if f"{proj.prefix}_osqp_{n}" in kinds]
    assert len(ro) == proj.manifest["osqp_const_arrays"] >= 8
    assert all(kinds[f"{proj.prefix}_osqp_{n}"] in "Rr" for n in ro), kinds
    # What stays writable: the iterate and (in mode 2) the factorization.
    assert kinds[f"{proj.prefix}_osqp_work_x_val"] in "BbDd"
    if which == "mat":
        assert kinds[f"{proj.prefix}_osqp_linsys_L_x"] in "Dd"
