"""Plant each bug of docs/reliability.md's "Planted bugs" table, one at a time, in a scratch copy
of the repository and run the tests that must catch it (then revert). Not collected by pytest.

    python tests/tools/planted_bugs.py [NAME-PART ...]     # all, or those whose name matches

Prints CAUGHT or NOT CAUGHT per planting; exit status 1 if any is not caught.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[2]
DST = Path(os.environ.get("TMPDIR", "/tmp")) / "qpmpc-planted" / "tree"
#: The live bug of issue 20: the gone flat module imported under an ImportError fallback.
LIVE_BUG = (
    "    try:\n        from ..terminal_cache import shared_builds as sb\n"
    "    except ImportError:  # pragma: no cover\n        return 0\n    return sb()\n"
)
BUGS = [
    (
        "live bug",
        "qpmpc/run/sweep_run.py",
        "    return shared_builds()\n",
        LIVE_BUG,
        ["tests/test_sweep.py::test_terminal_builds_count_the_sets_built"],
    ),
    (
        "live bug (ast check)",
        "qpmpc/run/sweep_run.py",
        "    return shared_builds()\n",
        LIVE_BUG,
        ["tests/test_architecture.py::test_no_import_error_fallback_around_our_own_modules"],
    ),
    (
        "store key without dt",
        "qpmpc/terminal/store.py",
        '            "dt": repr(float(dt)),\n',
        "",
        ["tests/test_terminal_cache.py::test_the_store_key_covers_every_field_that_changes_a_set"],
    ),
    (
        "store key without dt (2)",
        "qpmpc/terminal/store.py",
        '            "dt": repr(float(dt)),\n',
        "",
        ["tests/test_terminal_cache.py::test_a_set_stored_at_one_dt_is_not_loaded_at_another"],
    ),
    (
        "shared cache without dt",
        "qpmpc/terminal/cache.py",
        "        float(dt),\n        np.asarray(Q, float).tobytes(),",
        "        np.asarray(Q, float).tobytes(),",
        [
            "tests/test_terminal_cache.py::test_the_shared_cache_is_shared_only_by_identical_configurations"
        ],
    ),
    (
        "SMC saturation on v dropped",
        "qpmpc/plants/inner.py",
        "        qv = 1.0 if qv > 1.0 else (-1.0 if qv < -1.0 else qv)\n",
        "",
        [
            "tests/test_inner.py::test_sliding_mode_torque_is_the_formula_inside_and_outside_the_boundary_layer"
        ],
    ),
    (
        "velocity PI integral not reset",
        "qpmpc/plants/bullet_drive.py",
        "        self.iv = self.iw = 0.0\n",
        "        if not hasattr(self, 'iv'):\n            self.iv = self.iw = 0.0\n",
        ["tests/test_bullet_plant.py::test_reset_forgets_the_inner_loop_integral[velocity]"],
    ),
    (
        "torque law integral not reset",
        "qpmpc/plants/bullet_drive.py",
        "        self.inner.reset()\n",
        "        pass\n",
        ["tests/test_bullet_plant.py::test_reset_forgets_the_inner_loop_integral[torque]"],
    ),
    (
        "rows in completion order",
        "qpmpc/run/sweep.py",
        '    rows = [done[i]["row"] for i in sorted(done)]\n',
        '    rows = [r["row"] for r in done.values()]\n',
        ["tests/test_sweep.py::test_rows_are_in_run_order_whatever_order_the_log_holds"],
    ),
    (
        "activation at 0.9 X",
        "qpmpc/terminal/providers.py",
        "activate_below: float = 0.5",
        "activate_below: float = 0.9",
        ["tests/test_terminal_lqr.py::test_activation_thresholds_of_the_documented_defaults"],
    ),
    (
        "activation at the set",
        "qpmpc/terminal/providers.py",
        "g <= self.activate_below",
        "g <= 1.0",
        ["tests/test_terminal_lqr.py::test_activation_thresholds_of_the_documented_defaults"],
    ),
    (
        "deactivation at 1 X",
        "qpmpc/terminal/providers.py",
        "deactivate_above: float = 2.0",
        "deactivate_above: float = 1.0",
        ["tests/test_terminal_lqr.py::test_activation_thresholds_of_the_documented_defaults"],
    ),
    (
        "gate w upper bound from v_max",
        "qpmpc/mpc/controller.py",
        "self._u_hi = np.array([config.v_max, config.w_max])",
        "self._u_hi = np.array([config.v_max, config.v_max])",
        ["tests/test_faults.py::test_the_gate_box_is_the_configured_input_bounds"],
    ),
    (
        "gate lower w bound from v_max",
        "qpmpc/mpc/controller.py",
        "self._u_lo = np.array([0.0, -config.w_max])",
        "self._u_lo = np.array([0.0, -config.v_max])",
        ["tests/test_faults.py::test_the_gate_box_is_the_configured_input_bounds"],
    ),
    (
        "stage cost without cos",
        "qpmpc/model/metrics.py",
        "reference[:, 3] * np.cos(error[:, 2])",
        "reference[:, 3]",
        ["tests/test_sweep.py::test_a_run_row_matches_a_direct_simulation"],
    ),
    (
        "README figure",
        "README.md",
        "0.0007 0.132 ...",
        "0.0007 0.142 ...",
        ["tests/test_readme.py"],
    ),
    (
        "prove_writable disabled",
        "qpmpc/cli/common.py",
        "    path = Path(directory)\n    made = []\n",
        "    return\n    path = Path(directory)\n    made = []\n",
        ["tests/test_bad_input.py", "-k", "proc or prove_writable"],
    ),
    (
        "heading test dropped",
        "qpmpc/model/reference_csv.py",
        " | (gap_th > POSE_ATOL + POSE_RTOL * spin)",
        "",
        ["tests/test_bad_input_csv.py"],
    ),
    (
        "left twist for the mean",
        "qpmpc/model/reference_csv.py",
        "0.5 * (v[:-1] + v[1:]) * h, 0.5 * (w[:-1] + w[1:]) * h",
        "v[:-1] * h, w[:-1] * h",
        ["tests/test_bad_input_csv.py"],
    ),
]
only = sys.argv[1:]
missed = 0
shutil.rmtree(DST, ignore_errors=True)
shutil.copytree(
    SRC,
    DST,
    ignore=shutil.ignore_patterns(
        ".git",
        ".venv",
        ".qpmpc-cache",
        "__pycache__",
        "*.pyc",
        "bench-results",
        ".mypy_cache",
        ".ruff_cache",
        "build",
        "*.egg-info",
    ),
)
env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1")
for name, f, old, new, tests in BUGS:
    if only and not any(o in name for o in only):
        continue
    p = DST / f
    text = p.read_text()
    assert text.count(old) == 1, (name, text.count(old))
    p.write_text(text.replace(old, new))
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests],
        cwd=DST,
        env=env,
        capture_output=True,
        text=True,
    )
    p.write_text(text)
    last = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else r.stderr[-200:]
    caught = r.returncode == 1
    missed += not caught
    verdict = "CAUGHT" if caught else f"NOT CAUGHT rc={r.returncode}"
    print(f"{verdict}: {name}: {' '.join(tests)} -> {last}", flush=True)
sys.exit(1 if missed else 0)
