"""Mutation testing of the core modules with mutmut, each module against its own tests.

Not part of the default test run (pytest does not collect ``tests/tools``). Needs mutmut::

    pip install 'mutmut>=3.2'          # or: pip install -e '.[mutation]'
    python tests/tools/mutation.py models discretization
    python tests/tools/mutation.py            # every core module (hours on 2 cores)

Each module is tested in a scratch copy of the repository (``--workdir``, default
``/tmp/qpmpc-mutation``), so the working tree is never touched. Prints, per module, the score
``killed / (killed + survived)`` (timeouts count as killed, mutants no test reaches as
survived) and the diff of every surviving mutant; ``--json`` writes the same as a document.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

#: Module (dotted path under ``qpmpc``) -> its own tests: files (globs) under tests/, or pytest
#: node ids ``file::test``.
CORE_MODULES: dict[str, list[str]] = {
    "model.models": [
        "test_models.py",
        # the exact error map (error_map_jacobians, rollout) is tested next to its users
        "test_relinearize.py::test_error_map_is_the_se2_composition",
        "test_relinearize.py::test_rollout_matches_vectorized_map",
        "test_relinearize.py::test_jacobians_match_central_finite_differences",
        "test_properties.py::test_error_map_jacobians_match_central_differences",
        "test_properties.py::test_error_step_matches_moving_both_poses",
        "test_properties.py::test_trig_factor_series_match_the_exact_series",
        "test_properties.py::test_error_map_broadcasts_each_argument_and_fills_out",
        "test_properties.py::test_batched_model_functions_equal_per_sample",
        "test_properties.py::test_opposite_headings_give_plus_pi_in_both_error_forms",
        "test_properties.py::test_continuous_jacobians_broadcast_a_batch_in_any_argument",
        "test_properties.py::test_the_reference_is_an_equilibrium_of_the_error_dynamics",
        "test_properties.py::test_rollout_is_the_iterated_error_map",
    ],
    "model.discretization": ["test_discretization.py"],
    "model.stage": [
        "test_stage.py",
        # StageData.update is the fused form of the plain functions, tested bit for bit there
        "test_step_fast_paths.py::test_stage_update_is_bitwise_the_composed_plain_functions",
        "test_step_fast_paths.py::test_reference_linearization_is_bitwise_discretize_reference_plus_stage_residual",
    ],
    "model.references": [
        "test_references.py",
        "test_references_speed_paths.py",
        "test_bad_input_csv.py",
        "test_stage.py",  # PiecewiseTwist
        "test_bad_input_validation.py",  # the constructors' own checks
    ],
    "mpc.layout": ["test_qp_layout.py"],
    "mpc.qp": ["test_qp.py", "test_qp_layout.py", "test_qp_warm_start.py"],
    "mpc.linearization": [
        "test_relinearize.py",
        "test_stage.py",
        # the fused A, B, c and the cost terms against the plain functions, bit for bit
        "test_step_fast_paths.py::test_reference_linearization_is_bitwise_discretize_reference_plus_stage_residual",
    ],
    "mpc.controller": [
        "test_controller.py",
        "test_step_fast_paths.py",
        "test_faults.py",  # the gate and the rejected step
        "test_relinearize.py",  # the RTI ("previous") and SQP paths
        "test_rescue.py",  # the rescue solver path
    ],
    "mpc.fallback": [
        "test_faults.py",
        "test_controller.py::test_fallback_command_without_a_valid_pose_is_feedforward",
        "test_controller.py::test_reset_forgets_plan",
    ],
    "mpc.plan": [
        "test_faults.py",
        "test_qp_layout.py",
        "test_controller.py::test_fallback_command_without_a_valid_pose_is_feedforward",
        "test_controller.py::test_reset_forgets_plan",
    ],
    "terminal.certify": [
        # the checks against hand-written ones; the construction that calls them (a fresh set
        # per session: the test cache lives in a temporary directory)
        "test_terminal_certify.py",
        "test_terminal_lqr.py",
        "test_terminal_verify.py::test_a_loosened_construction_tolerance_is_caught",
    ],
    "terminal.verify_primitives": ["test_terminal_verify.py"],
    # the store's file format and keys; the cache's keying, stats and sharing; the search is
    # exercised by every test that builds a set (the independent verifier checks the result)
    "terminal.store": ["test_terminal_cache.py"],
    "terminal.cache": [
        "test_terminal_cache.py",
        "test_terminal_lqr.py",
        "test_sweep.py::test_terminal_builds_count_the_sets_built",  # shared_builds
    ],
    # the construction against its docstring, the optimizer's parts on a synthetic landscape;
    # test_terminal_lqr.py and test_terminal_small_dt.py (45 sets, ~30 s) also build sets but
    # are left out for time (every surviving mutant would pay them)
    "terminal.search": ["test_terminal_search.py", "test_terminal_cache.py"],
    # the per-step iteration budget; the two-point plant (a Husky run, ~8 s, once per module)
    "run.loop": [
        "test_loop.py",
        "test_faults.py",
        "test_loop_step_budget.py",
        "test_bullet_loop.py",
    ],
    "run.loop_clocks": ["test_loop_clocks.py", "test_loop.py"],
    "model.reference_csv": [
        "test_bad_input_csv.py",
        "test_references.py",
        "test_properties.py::test_csv_parser_parses_or_raises_reference_data_error",
    ],
    # one compiled project per run; the soak of the same file is left out (8 s per mutant)
    "codegen.binding": [
        "test_codegen_faults.py::test_a_bad_pose_is_input_error_as_in_python_and_the_c_step_goes_on",
        "test_codegen_faults.py::test_teleport_and_heading_jump_match_python_in_lockstep",
        "test_codegen_faults.py::test_a_nan_in_the_reference_window_is_input_error_and_the_loop_goes_on",
        "test_codegen_faults.py::test_one_iteration_solver_falls_back_like_python",
        "test_codegen_faults.py::test_fixed_rate_loop_around_the_c_step_counts_every_outcome_and_never_dies",
        "test_codegen_faults.py::test_every_reported_field_of_the_c_step_equals_python_in_a_closed_loop",
        "test_codegen_faults.py::test_set_max_iter_refuses_what_the_python_controller_refuses",
        "test_codegen_faults.py::test_a_malformed_array_pose_is_refused_as_in_python",
        "test_codegen_faults.py::test_fallback_command_without_a_pose_is_python_s",
        "test_codegen_faults.py::test_a_library_that_is_missing_or_of_another_config_is_refused",
        "test_codegen.py::test_generated_step_result_fields",
        "test_codegen.py::test_vectors_build_refuses_a_window_it_was_not_generated_for",
        "test_codegen.py::test_twist_outside_the_tables_gets_cost_only_ingredients",
    ],
    # issue 20's second pass: the plants, the campaign, the providers and the generator
    "plants.inner": ["test_inner.py"],
    "plants.cascade": ["test_cascade.py", "test_inner.py"],
    # the plant's mechanics in small worlds (test_bullet_plant.py's closed-loop runs and full
    # calibrations take minutes per mutant)
    "plants.bullet": ["test_bullet_fast.py"],
    "plants.bullet_calibration": ["test_bullet_fast.py"],
    # the Dask campaigns run on threads of the test process; under mutmut's default "fork"
    # isolation they stalled (see ISOLATION), so run.sweep runs with a fork server
    "run.sweep": [
        "test_sweep_outputs.py",
        "test_sweep_execution.py",
        "test_sweep.py::test_dask_campaign_equals_serial",
        "test_sweep.py::test_resumed_campaign_equals_uninterrupted",
        "test_sweep.py::test_campaign_on_an_existing_scheduler",
        "test_sweep.py::test_rows_are_in_run_order_whatever_order_the_log_holds",
        "test_sweep.py::test_cli_sweep",
        "test_sweep.py::test_missing_dask_says_how_to_install",
        "test_sweep.py::test_unknown_controller_is_refused_before_running",
        "test_sweep.py::test_terminal_builds_count_the_sets_built",
        "test_sweep_checks.py::test_a_missing_reference_file_stops_the_campaign_before_any_run",
        "test_sweep_checks.py::test_a_bad_reference_file_and_a_bad_output_are_refused_up_front",
        "test_sweep_checks.py::test_the_summary_records_the_code_revision",
    ],
    "run.sweep_run": [
        "test_sweep_run.py",
        "test_sweep.py::test_a_run_row_matches_a_direct_simulation",
        "test_sweep.py::test_csv_reference_and_start_offset",
        "test_sweep.py::test_terminal_builds_count_the_sets_built",
        "test_sweep.py::test_unknown_controller_is_refused_before_running",
        "test_sweep_checks.py::test_mass_scale_changes_the_dynamic_robot_not_its_inner_model",
        "test_sweep_checks.py::test_a_husky_row_runs_in_the_changed_world",
    ],
    # the format alone (no campaign is run by these)
    "run.sweep_config": [
        "test_sweep_config.py",
        "test_sweep.py::test_toml_and_json_give_the_same_campaign",
        "test_sweep.py::test_random_mode_is_seeded_and_in_range",
        "test_sweep.py::test_bad_campaigns_raise",
        "test_sweep_checks.py::test_bad_robustness_axes_raise",
        "test_sweep_checks.py::test_the_new_axes_expand_and_leave_old_digests_alone",
    ],
    "terminal.providers": [
        "test_terminal_providers.py",
        "test_terminal_lqr.py",
        "test_terminal_soft.py",
        "test_terminal_grid.py",
        "test_paper_region.py",
    ],
    # the tables in Python (test_terminal_grid.py, the old entry, tests terminal.grid_tables);
    # the compiled ones are checked in test_codegen.py, one compile per mutant
    "codegen.tables": ["test_codegen_tables.py"],
    # the generator without compiling (test_codegen.py compiles a project per fixture)
    "codegen.generate": ["test_codegen_generate.py", "test_codegen_data_tables.py"],
}
#: mutmut's ``process_isolation`` per module (default ``fork``: every mutant's test run is forked
#: from mutmut's main process, which has run the tests once to collect stats). A module whose
#: tests start threads (a Dask client: its event loop and offload executor) needs a fork
#: server, which only collects the tests before forking: a fork of a process whose threads
#: are gone waits forever on work handed to them.
ISOLATION: dict[str, str] = {"run.sweep": "forkserver"}
#: The flat names used before the subpackages, still accepted on the command line.
ALIASES = {"models": "model.models", "discretization": "model.discretization"}
KILLED = ("killed", "timeout", "segfault", "suspicious")
NOT_KILLED = ("survived", "no tests")


def module_path(module: str) -> str:
    """``model.stage`` -> ``qpmpc/model/stage.py`` (relative to the repository root)."""
    return "qpmpc/" + ALIASES.get(module, module).replace(".", "/") + ".py"


def _mutmut_config(module: str, tests: list[str], timeout_multiplier: float | None = None) -> str:
    module = ALIASES.get(module, module)
    sel = ", ".join(json.dumps(f"tests/{t}") for t in tests)
    # mutmut stops a mutant after 2 x multiplier x (its tests' time + 1 s) of CPU (default 15)
    extra = "" if timeout_multiplier is None else f"timeout_multiplier = {timeout_multiplier}\n"
    return (
        "\n[tool.mutmut]\n"
        'source_paths = ["qpmpc/"]\n'
        f'only_mutate = ["{module_path(module)}"]\n'
        f"pytest_add_cli_args_test_selection = [{sel}]\n"
        'pytest_add_cli_args = ["-q", "-x", "-p", "no:cacheprovider"]\n'
        f'process_isolation = "{ISOLATION.get(module, "fork")}"\n' + extra
    )


def prepare(
    module: str,
    workdir: Path,
    tests: list[str] | None = None,
    timeout_multiplier: float | None = None,
    resume: bool = False,
) -> Path:
    """A scratch copy of the package, the tests and pyproject.toml with a mutmut section.

    ``tests`` replaces the module's map (files or node ids under tests/, as in CORE_MODULES).
    ``resume`` keeps an existing copy and its verdicts (mutmut then runs the mutants not yet
    checked); only the mutmut section is rewritten.
    """
    module = ALIASES.get(module, module)
    if not (ROOT / module_path(module)).is_file():
        raise SystemExit(f"mutation: no module {module_path(module)}")
    tests = tests or CORE_MODULES.get(module) or [f"test_{module.rpartition('.')[2]}*.py"]
    found = []
    for pat in tests:
        name, sep, node = pat.partition("::")
        found += sorted(p.name + sep + node for p in (ROOT / "tests").glob(name))
    if not found:
        raise SystemExit(f"mutation: no tests for module {module!r} ({tests})")
    dest = workdir / module
    config = _mutmut_config(module, found, timeout_multiplier)
    if resume and (dest / "mutants").is_dir():
        (dest / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text() + config)
        return dest
    shutil.rmtree(dest, ignore_errors=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "tools")
    shutil.copytree(ROOT / "qpmpc", dest / "qpmpc", ignore=ignore)
    shutil.copytree(ROOT / "tests", dest / "tests", ignore=ignore)
    text = (ROOT / "pyproject.toml").read_text()
    (dest / "pyproject.toml").write_text(text + config)
    return dest


def _run(
    cmd: list[str], cwd: Path, log, time_limit: float | None = None
) -> subprocess.CompletedProcess | None:
    """Run ``cmd``; ``None`` when it was stopped after ``time_limit`` seconds."""
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.Popen(
        cmd,
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=time_limit)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)  # mutmut and its forked test workers
        out, err = proc.communicate()
        log.write(f"$ {' '.join(cmd)}  [stopped after {time_limit} s]\n{out}\n{err}\n")
        return None
    log.write(f"$ {' '.join(cmd)}\n{out}\n{err}\n")
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def mutate(
    module: str,
    workdir: Path,
    jobs: int,
    time_limit: float | None = None,
    tests: list[str] | None = None,
    mutants: list[str] | None = None,
    timeout_multiplier: float | None = None,
    resume: bool = False,
) -> dict:
    """Run mutmut on ``module``; returns counts, score and the surviving mutants' diffs.

    With ``time_limit`` (seconds) the run is stopped then and the counts are partial: mutants
    not yet run are counted as ``not checked`` and left out of the score. ``tests`` replaces
    the module's map; ``mutants`` (mutmut names, ``*`` globs) runs only those, the others
    are counted ``not checked``.
    """
    module = ALIASES.get(module, module)
    dest = prepare(module, workdir, tests, timeout_multiplier, resume)
    t0 = time.monotonic()
    with open(dest / "mutation.log", "w") as log:
        cmd = [sys.executable, "-m", "mutmut", "run", "--max-children", str(jobs), *(mutants or [])]
        run = _run(cmd, dest, log, time_limit)
        partial = run is None
        if run is not None and run.returncode != 0:
            raise SystemExit(f"mutation: mutmut run failed for {module}; see {dest}/mutation.log")
        res = _run([sys.executable, "-m", "mutmut", "results", "--all", "true"], dest, log)
        statuses: dict[str, str] = {}
        for line in res.stdout.splitlines():
            name, _, status = line.strip().rpartition(": ")
            if name:
                statuses[name] = status.strip()
        survivors = {}
        for name, status in statuses.items():
            if status in NOT_KILLED:
                diff = _run([sys.executable, "-m", "mutmut", "show", name], dest, log).stdout
                survivors[name] = {"status": status, "diff": diff.strip()}
    counts: dict[str, int] = {}
    for s in statuses.values():
        counts[s] = counts.get(s, 0) + 1
    killed = sum(counts.get(k, 0) for k in KILLED)
    alive = sum(counts.get(k, 0) for k in NOT_KILLED)
    return {
        "module": module,
        "tests": CORE_MODULES.get(module),
        "counts": counts,
        "score": killed / (killed + alive) if killed + alive else None,
        "survivors": survivors,
        "seconds": round(time.monotonic() - t0, 1),
        "partial": partial,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("modules", nargs="*", help=f"default: {' '.join(CORE_MODULES)}")
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/qpmpc-mutation"))
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--json", type=Path, help="write the results to this file")
    ap.add_argument(
        "--time-limit", type=float, help="stop each module after this many seconds (partial counts)"
    )
    ap.add_argument(
        "--tests", nargs="+", help="replace the module's tests (files or node ids under tests/)"
    )
    ap.add_argument(
        "--mutants", nargs="+", help="run only these mutants (mutmut names, * globs; one module)"
    )
    ap.add_argument(
        "--timeout-multiplier",
        type=float,
        help="mutmut's timeout_multiplier (default 15): a mutant that loops forever costs "
        "2 x this x its tests' time",
    )
    ap.add_argument(
        "--resume",
        action="store_true",
        help="keep the module's scratch copy and its verdicts; run the mutants not checked",
    )
    args = ap.parse_args(argv)
    if (args.tests or args.mutants) and len(args.modules) != 1:
        ap.error("--tests and --mutants need exactly one module")
    out = []
    failed = 0
    for module in args.modules or list(CORE_MODULES):
        try:
            r = mutate(
                module,
                args.workdir,
                args.jobs,
                args.time_limit,
                args.tests,
                args.mutants,
                args.timeout_multiplier,
                args.resume,
            )
        except SystemExit as exc:  # this module's run failed: report it, go on with the next
            print(exc, flush=True)
            failed += 1
            continue
        out.append(r)
        score = "n/a" if r["score"] is None else f"{100 * r['score']:.1f}%"
        part = " PARTIAL" if r["partial"] else ""
        print(f"{r['module']}: score {score}{part} {r['counts']} ({r['seconds']} s)", flush=True)
        for name, s in r["survivors"].items():
            print(
                f"  {s['status']}: {name}\n"
                + "\n".join("    " + ln for ln in s["diff"].split("\n"))
            )
        if args.json:
            args.json.write_text(json.dumps(out, indent=1))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
