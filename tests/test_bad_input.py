"""Bad input on every CLI path: exit code 2, one line on stderr, no traceback, nothing lost.

Each case runs ``qpmpc.cli.main.main`` in-process with a pre-existing output file (or directory) and
checks that it is untouched afterwards: every check happens before the work starts, and outputs
are written atomically.
"""

from __future__ import annotations

import os

import pytest

from qpmpc.cli.main import build_parser, main

SENTINEL = b"previous output, must survive\n"

# (argv after the subcommand's base, expected message fragment); "{json}", "{dir}", "{tmp}" are
# replaced by the pre-existing output file, output directory and the test's scratch directory.
SIMULATE = [
    (["--duration", "1e9"], "control steps"),
    (["--dt", "1e-9"], "control steps"),
    (["--dt", "1e-300", "--duration", "1e300"], "= inf control steps"),
    (["--horizon", "100000"], "at most 1000"),
    (["--horizon", "900", "--duration", "10000"], "QP stages"),
    (["--duration", "inf"], "--duration must be a finite number"),
    (["--duration", "Inf"], "--duration must be a finite number"),
    (["--duration=-INF"], "--duration must be a finite number"),
    (["--duration", "NaN"], "--duration must be a finite number"),
    (["--dt", "nan"], "--dt must be a finite number"),
    (["--dt", "1e999"], "--dt must be a finite number"),
    (["--v-max", "INFINITY"], "--v-max must be a finite number"),
    (["--horizon", "1e3"], "--horizon must be an integer"),
    (["--initial-pose=1,Inf,0"], "three finite numbers"),
    (["--plot", "{tmp}/out.txt"], "--plot must end in .png"),
    (["--plot", "{tmp}/out.json"], "--plot must end in .png"),
    (["--json", "{tmp}/out.png"], "--json must end in .json"),
    (["--json", "{dir}"], "must end in .json"),
    (["--json", "{tmp}/isdir.json"], "is a directory"),
    (["--json", "{json}/x.json"], "is a file"),
    (["--plot", "{json}/x.png"], "is a file"),
    (["--inner", "smc"], "only valid with --plant dynamic"),
    (["--plant", "dynamic", "--inner-rate", "1e9"], "inner-loop steps"),
    (["--plant", "dynamic", "--inner-rate=-Inf"], "--inner-rate must be a finite number"),
    (["--plant", "dynamic", "--disturbance-amplitude", "nan,1"], "two finite numbers"),
    (["--plant", "dynamic", "--model-error", "0,1"], "two finite numbers > 0"),
    (["--plant", "dynamic", "--disturbance-seed", "1.5"], "must be an integer"),
    (["--controller", "pid"], "--controller must be one of"),
    (["--plant", "rocket"], "--plant must be one of"),
    (["--bogus-flag"], "unrecognized arguments"),
]
VERIFY = [
    (["--samples", "10000000"], "--samples must be <= 1000000"),
    (["--samples", "1.5"], "--samples must be an integer"),
    (["--dt", "1e-6"], "point-steps"),
    (["--dt", "1e-320"], "inf point-steps"),
    (["--dt", "NaN"], "--dt must be finite"),
    (["--v-max", "inf"], "--v-max must be finite"),
    (["--w-max=-INF"], "--w-max must be finite"),
    (["--json", "{tmp}/report.txt"], "--json must end in .json"),
    (["--json", "{tmp}/isdir.json"], "is a directory"),
    (["--json", "{json}/x.json"], "is a file"),
    (["--mode", "ellipsoid"], "--mode must be one of"),
]
PAPER = [
    (["--duration", "1e9"], "control steps"),
    (["--duration", "nan"], "--duration must be a finite number"),
    (["--duration=-Inf"], "--duration must be a finite number"),
    (["--inner-rate", "1e7"], "inner-loop steps"),
    (["--inner-rate", "1e308"], "inner-loop steps"),
    (["--inner-rate", "INF"], "--inner-rate must be a finite number"),
    (["--inner-rate", "333"], "whole multiple"),
    (["--disturbance-amplitude", "inf"], "two finite numbers"),
    (["--model-error=-1,1"], "two finite numbers > 0"),
    (["--terminal", "bogus"], "--terminal must be one of"),
]
PAPER_OUT = [
    # --out given in the case itself (replaces the pre-existing directory)
    (["--out", "{json}"], "must be a directory"),
    (["--out", "{json}/sub"], "is a file"),
    (["--out", "{tmp}/blocked"], "is a directory"),  # blocked/paper.json is a directory
]

# Subcommands of other modules (each table runs only when its subcommand is registered).
PLUGINS = {
    "codegen": (
        ["codegen", "--scenario", "circle", "--out", "{dir}"],
        [
            (["--prefix", "1abc"], "C identifier"),
            (["--prefix", "int"], "C identifier"),
            (["--prefix", "my-mpc"], "C identifier"),
            (["--out", "{json}"], "{json}"),
            (["--dt", "Inf"], "--dt must be a finite number"),
            (["--duration", "NaN"], "--duration must be a finite number"),
            (["--horizon", "0"], "--horizon must be >= 1"),
            (["--osqp-parameters", "vectors"], "'vectors' does not fit this controller: terminal"),
            (["--osqp-parameters", "both"], "invalid choice: 'both'"),
        ],
    ),
    "bench": (
        ["bench", "--quick", "--no-plots", "--out", "{dir}"],
        [
            (["--steps=-5"], "--steps must be >= 1"),
            (["--warmup=-1"], "--warmup must be >= 0"),
            (["--cases", "nope"], "nope"),
            (["--horizons", "0"], "--horizons"),
            (["--out", "{json}"], "{json}"),
        ],
    ),
    "sweep": (
        ["sweep", "--out", "{dir}"],
        [
            (["--config", "{tmp}/none.toml"], "none.toml"),
            (["--config", "{json}"], "prev.json"),
        ],
    ),
}
PLUGIN_CASES = [
    pytest.param(name, extra, match, id=f"{name}-{i}")
    for name, (_, rows) in PLUGINS.items()
    for i, (extra, match) in enumerate(rows)
]


def _fill(argv: list[str], ctx: dict) -> list[str]:
    return [a.format(**ctx) for a in argv]


@pytest.fixture
def ctx(tmp_path):
    """Pre-existing outputs: a JSON file, an output directory holding paper.json, a directory
    named like a JSON file, and a directory whose paper.json is itself a directory."""
    out_dir = tmp_path / "outdir"
    out_dir.mkdir()
    (out_dir / "paper.json").write_bytes(SENTINEL)
    (tmp_path / "isdir.json").mkdir()
    (tmp_path / "blocked" / "paper.json").mkdir(parents=True)
    j = tmp_path / "prev.json"
    j.write_bytes(SENTINEL)
    return {"json": str(j), "dir": str(out_dir), "tmp": str(tmp_path)}


def _snapshot(root) -> dict:
    return {str(p): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


def _check_fails_cleanly(
    argv: list[str], match: str, capsys, tmp_path, prefixes=("qpmpc: error:",)
) -> None:
    before = _snapshot(tmp_path)
    assert main(argv) == 2
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert err.startswith(prefixes), err
    assert "\n" not in err and "Traceback" not in err
    assert match in err, err
    assert _snapshot(tmp_path) == before  # nothing written, nothing lost


@pytest.mark.parametrize("extra,match", SIMULATE)
def test_simulate(extra, match, ctx, capsys, tmp_path):
    base = ["simulate", "--scenario", "circle", "--no-progress"]
    if not any(a in ("--json",) for a in extra):
        base += ["--json", ctx["json"]]
    _check_fails_cleanly(base + _fill(extra, ctx), match, capsys, tmp_path)


@pytest.mark.parametrize("extra,match", VERIFY)
def test_verify_terminal(extra, match, ctx, capsys, tmp_path):
    base = ["verify-terminal", "--v-r", "0.3", "--w-r", "0.3"]
    if "--json" not in extra:
        base += ["--json", ctx["json"]]
    _check_fails_cleanly(base + _fill(extra, ctx), match, capsys, tmp_path)


@pytest.mark.parametrize("extra,match", PAPER + PAPER_OUT)
def test_paper(extra, match, ctx, capsys, tmp_path):
    base = ["paper", "--no-progress"]
    if "--out" not in extra:
        base += ["--out", ctx["dir"]]
    _check_fails_cleanly(base + _fill(extra, ctx), match, capsys, tmp_path)


@pytest.mark.parametrize("name,extra,match", PLUGIN_CASES)
def test_plugin_subcommands(name, extra, match, ctx, capsys, tmp_path):
    if name not in _subcommands():
        pytest.skip(f"subcommand {name} is not registered")
    base, _ = PLUGINS[name]
    base = [a for a in base if not ("--out" in extra and a in ("--out", "{dir}"))]
    argv = _fill(base + extra, ctx)
    # bench keeps the prefix of its standalone entry point (bench/run.py)
    prefixes = ("qpmpc: error:", f"{name}: error:")
    _check_fails_cleanly(argv, match.format(**ctx), capsys, tmp_path, prefixes)


@pytest.mark.parametrize(
    "argv,match",
    [
        ([], "the following arguments are required: COMMAND"),
        (["frobnicate"], "invalid choice"),
        (["scenarios", "extra"], "unrecognized arguments"),
    ],
)
def test_top_level(argv, match, capsys, tmp_path):
    _check_fails_cleanly(argv, match, capsys, tmp_path)


def _subcommands() -> list[str]:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return sorted(sub.choices)


@pytest.mark.parametrize("command", _subcommands())
def test_every_subcommand_refuses_an_unknown_flag(command, capsys, tmp_path):
    """Also covers subcommands registered by plug-in modules (a missing required flag may be
    reported first)."""
    _check_fails_cleanly([command, "--no-such-flag-xyz"], "argument", capsys, tmp_path)


def test_expected_subcommands_are_registered():
    assert {"scenarios", "simulate", "verify-terminal", "paper"} <= set(_subcommands())


_PROC = "/proc/qpmpc-no-such-dir"
UNWRITABLE = [
    (["simulate", "--scenario", "circle", "--json", f"{_PROC}/run.json"], "--json"),
    (["simulate", "--scenario", "circle", "--plot", "/proc/run.png"], "--plot"),
    (["verify-terminal", "--v-r", "0.3", "--w-r", "0.3", "--json", "/proc/r.json"], "--json"),
    (["paper", "--no-progress", "--out", _PROC], "--out"),
    (["codegen", "--scenario", "circle", "--out", _PROC], _PROC),
    (["sweep", "--config", "{config}", "--workers", "0", "--no-progress", "--out", _PROC], "--out"),
]


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc (Linux)")
@pytest.mark.parametrize(
    ("argv", "match"), UNWRITABLE, ids=[f"{a[0]}-{i}" for i, (a, _) in enumerate(UNWRITABLE)]
)
def test_an_output_that_cannot_be_written_fails_before_any_work(argv, match, capsys, tmp_path):
    """Permission bits say yes to root under /proc; the check proves the directory takes a
    file, so the refusal comes before any run (nothing printed on stdout)."""
    if argv[0] not in _subcommands():
        pytest.skip(f"subcommand {argv[0]} is not registered")
    config = tmp_path / "c.json"
    config.write_text('{"duration": 1.0, "axes": {"plant": ["kinematic"]}}')
    _check_fails_cleanly([a.format(config=config) for a in argv], match, capsys, tmp_path)
    assert capsys.readouterr().out == ""


def test_prove_writable_leaves_nothing_behind(tmp_path):
    from qpmpc.cli.common import CLIError, output_dir, output_file, prove_writable

    before = _snapshot(tmp_path)
    prove_writable("--out", tmp_path / "new" / "deeper")
    output_dir("--out", tmp_path / "a" / "b")
    output_file("--json", str(tmp_path / "c" / "run.json"), (".json",))
    prove_writable("--out", tmp_path)  # an existing directory: its probe file removed
    assert _snapshot(tmp_path) == before
    (tmp_path / "file").write_text("x")
    with pytest.raises(CLIError, match="--out: cannot create or write into"):
        prove_writable("--out", tmp_path / "file" / "sub")
