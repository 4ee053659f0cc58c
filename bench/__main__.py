"""``python -m bench [--quick] [--json FILE] ...``: the real-time loop benchmark suite.

Writes ``<out>/<name>.json``, ``<name>.md`` and PNG plots (``<name>_stages.png``,
``<name>_horizon.png``, ``<name>_cost_time.png``) into ``--out DIR`` (default
``./bench-results``, git-ignored: a run never modifies tracked files; the committed figures of
``bench/results/`` are rewritten only with ``--out bench/results``); prints the summary and which
targets hold. Flags: see ``python -m bench --help`` (defined in ``bench/options.py``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

from bench.options import CASES, CONTROLLER_NAMES, DEFAULT_CASES, DEFAULT_OUT, add_arguments

from . import case_controllers, case_horizon, case_loop, case_reference, case_startup
from .machine import finish, machine_info, pin_target, pinned
from .summary import markdown
from .targets import evaluate, lines

#: The committed figures (read for ``codegen_driver``; written only when ``--out`` names it).
RESULTS = Path(__file__).resolve().parent / "results"

#: Sizes per mode; flags override them.
MODES = {
    "quick": dict(
        steps=1000,
        warmup=100,
        nmpc_steps=200,
        horizons=[10, 20, 40, 80, 160],
        loop_ticks={100.0: 1000, 50.0: 500},
        qps=300,
        warm_repeats=1,
        ref_calls=2000,
        instr_steps=100,
        instr_warmup=20,
    ),
    "full": dict(
        steps=3000,
        warmup=200,
        nmpc_steps=1000,
        horizons=[10, 20, 40, 80, 160],
        loop_ticks={100.0: 3000, 50.0: 1500},
        qps=1000,
        warm_repeats=3,
        ref_calls=20000,
        instr_steps=300,
        instr_warmup=50,
    ),
}


class BenchError(Exception):
    """Bad suite options: one line, exit code 2."""


def _settings(args) -> dict:
    mode = "quick" if args.quick else "full"
    s = {**MODES[mode], "mode": mode}
    for key in ("steps", "warmup", "nmpc_steps", "horizons", "qps", "instr_steps", "instr_warmup"):
        val = getattr(args, key, None)
        if val is not None:
            s[key] = val
    if args.loop_ticks is not None:
        s["loop_ticks"] = dict.fromkeys(s["loop_ticks"], args.loop_ticks)
    for key in ("steps", "nmpc_steps", "qps", "block", "instr_steps"):
        v = s.get(key, getattr(args, key, None))
        if v is not None and v < 1:
            raise BenchError(f"--{key.replace('_', '-')} must be >= 1, got {v}")
    for key in ("warmup", "instr_warmup"):
        if s[key] < 0:
            raise BenchError(f"--{key.replace('_', '-')} must be >= 0, got {s[key]}")
    if not s["horizons"] or min(s["horizons"]) < 1:
        raise BenchError(f"--horizons must be integers >= 1, got {s['horizons']}")
    if args.loop_ticks is not None and args.loop_ticks < 10:
        raise BenchError(f"--loop-ticks must be >= 10, got {args.loop_ticks}")
    s["cases"] = args.cases or ([] if args.instructions else list(DEFAULT_CASES))
    if args.instructions and "instructions" not in s["cases"]:
        s["cases"].append("instructions")
    bad = [c for c in s["cases"] if c not in CASES]
    if bad:
        raise BenchError(f"unknown case(s) {', '.join(bad)}; choose from {', '.join(CASES)}")
    s["controllers"] = args.controllers or list(CONTROLLER_NAMES)
    bad = [c for c in s["controllers"] if c not in CONTROLLER_NAMES]
    if bad:
        raise BenchError(
            f"unknown controller(s) {', '.join(bad)}; choose from {', '.join(CONTROLLER_NAMES)}"
        )
    _instruction_settings(s, args)
    try:
        s["cpu"] = pin_target(getattr(args, "cpu", None))
    except ValueError as exc:
        raise BenchError(str(exc)) from None
    s["name"] = args.name or (mode if s["cases"] != ["instructions"] else f"{mode}-instructions")
    if not s["name"].replace("-", "").replace("_", "").isalnum():
        raise BenchError(f"--name must be letters, digits, - or _, got {s['name']!r}")
    return s


def _instruction_settings(s: dict, args) -> None:
    from .case_instructions import SCENARIOS, TERMINALS

    s["instr_scenarios"] = args.instr_scenarios or list(SCENARIOS)
    s["instr_terminals"] = args.instr_terminals or list(TERMINALS)
    s["instr_kinds"] = args.instr_kinds or ["c", "python"]
    from qpmpc.run.scenarios import SCENARIOS as KNOWN

    for key, known in (
        ("instr_scenarios", KNOWN),
        ("instr_terminals", TERMINALS),
        ("instr_kinds", ("c", "python")),
    ):
        bad = [x for x in s[key] if x not in known]
        if bad:
            raise BenchError(
                f"unknown --{key.replace('_', '-')} {', '.join(bad)}; choose from "
                f"{', '.join(known)}"
            )


def _log(msg: str) -> None:
    print(msg, flush=True)


def run_cases(s: dict, args, doc: dict) -> dict:
    """Run the selected cases into ``doc``; returns the controller runs (for the plots)."""
    runs = {}
    cases = s["cases"]
    if "reference" in cases:
        _log("reference window")
        doc["reference_window"] = case_reference.run(s["ref_calls"])
    if "controllers" in cases:
        _log("controllers")
        with pinned(s["cpu"]):
            res = case_controllers.run(
                args.scenario,
                20,
                s["steps"],
                s["warmup"],
                s["nmpc_steps"],
                s["controllers"],
                args.block,
                log=_log,
            )
        res["details"]["cpu"] = s["cpu"]
        doc["controllers"], doc["controllers_details"] = res["controllers"], res["details"]
        runs = res["runs"]
        if "nmpc" in s["controllers"]:
            doc["notes"].append(
                f"nmpc runs {s['nmpc_steps']} timed steps (the others {s['steps']}): an IPOPT step "
                "costs milliseconds; the closed-loop cost is over the steps every controller ran"
            )
    if "horizon" in cases:
        _log("horizon scaling")
        doc["horizon_scaling"] = case_horizon.run(
            args.scenario, s["horizons"], s["steps"], s["warmup"], args.block, log=_log
        )
    if "loop" in cases:
        _log("fixed-rate loop")
        doc["realtime_loop"] = case_loop.run(
            list(s["loop_ticks"]), ["kinematic", "dynamic"], s["loop_ticks"], 0.5, log=_log
        )
    if "backends" in cases:
        _log("QP backends")
        doc["qp_backends"] = case_backends_run(args.scenario, s)
    if "startup" in cases:
        _log("start-up")
        doc["startup"] = case_startup.run(args.scenario, 20, s["warm_repeats"], log=_log)
    if "instructions" in cases:
        from . import case_instructions

        _log("instruction counts (callgrind)")
        doc["instructions"] = case_instructions.run(
            s["instr_steps"],
            s["instr_warmup"],
            s["instr_scenarios"],
            s["instr_terminals"],
            log=_log,
            kinds=s["instr_kinds"],
            work=Path(args.instr_work) if args.instr_work else None,
        )
    return runs


def case_backends_run(scenario: str, s: dict) -> dict:
    from . import case_backends

    return case_backends.run(scenario, 20, s["qps"], s["warmup"], log=_log)


def _codegen_driver(doc: dict) -> None:
    """The C driver-loop figures of ``bench/bench_codegen.py`` (its last run, another process),
    when its results are there: ``codegen_driver`` with their date."""
    path = RESULTS / "codegen.json"
    try:
        other = json.loads(path.read_text())
        doc["codegen_driver"] = {
            "source": str(path),
            "date": other.get("date"),
            "load_average": other.get("load_average"),
            "figure8": other["references"]["figure8"],
        }
    except (OSError, ValueError, KeyError, TypeError):
        return


def _sample_notes(doc: dict) -> None:
    """A note for every figure taken over fewer than 1000 samples."""
    short = []
    for name, row in doc.get("controllers", {}).items():
        n = row.get("steps_timed")
        if n is not None and n < 1000:
            short.append(f"{name} ({n} steps)")
    for r in doc.get("realtime_loop", []):
        if r.get("ticks") is not None and r["ticks"] < 1000:
            short.append(f"loop {r['rate_hz']:g} Hz {r['plant']} ({r['ticks']} ticks)")
    b = doc.get("qp_backends")
    if b and b["qps"] < 1000:
        short.append(f"QP backends ({b['qps']} QPs)")
    if short:
        doc["notes"].append(
            "fewer than 1000 samples (run the full mode for more): " + ", ".join(short)
        )


def _finite(x):
    """``x`` with every non-finite float replaced by ``None`` (strict JSON)."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _plots(doc: dict, runs: dict, s: dict, out: Path) -> list[str]:
    from . import plots

    files = []
    name = s["name"]
    if runs:
        files.append(plots.stage_histograms(runs, s["warmup"], out / f"{name}_stages.png"))
    if doc.get("horizon_scaling"):
        files.append(plots.horizon_scaling(doc["horizon_scaling"], out / f"{name}_horizon.png"))
    if doc.get("controllers"):
        files.append(plots.cost_vs_time(doc["controllers"], out / f"{name}_cost_time.png"))
    return [str(f) for f in files]


def _writable(out: Path, files: list[Path]) -> str | None:
    """Why the results cannot be written (``None``: they can), proven by writing: the directory
    is made and a temporary file written and removed, for ``out`` and each file's folder."""
    for d in [out, *(f.parent for f in files)]:
        try:
            d.mkdir(parents=True, exist_ok=True)
            probe = d / f".qpmpc-bench-probe-{os.getpid()}"
            probe.write_text("")
            probe.unlink()
        except OSError as exc:
            return f"cannot write results into {d}: {exc.strerror or exc}"
    return None


def run_suite(args, prog: str = "bench") -> int:
    """Run the suite for parsed ``args``; returns the exit code (2: bad options, one line on
    stderr prefixed with ``prog``)."""
    try:
        s = _settings(args)
    except BenchError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out if args.out else DEFAULT_OUT)
    why = _writable(out, [Path(args.json)] if args.json else [])
    if why is not None:
        print(f"{prog}: error: {why}", file=sys.stderr)
        return 2
    t_start = time.perf_counter()
    doc = {
        "name": s["name"],
        "mode": s["mode"],
        "machine": machine_info(),
        "notes": [],
        "settings": {k: v for k, v in s.items() if k != "loop_ticks"},
        "controllers": {},
        "horizon_scaling": [],
    }
    doc["settings"]["loop_ticks"] = {f"{k:g}": v for k, v in s["loop_ticks"].items()}
    runs = run_cases(s, args, doc)
    _codegen_driver(doc)
    _sample_notes(doc)
    finish(doc["machine"])
    doc["targets"] = evaluate(doc)
    doc["wall_time_s"] = time.perf_counter() - t_start
    if not args.no_plots:
        doc["plots"] = _plots(doc, runs, s, out)
    text = json.dumps(_finite(doc), indent=1, default=float, allow_nan=False)
    paths = [out / f"{s['name']}.json"] + ([Path(args.json)] if args.json else [])
    for p in paths:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    md = markdown(doc)
    (out / f"{s['name']}.md").write_text(md)
    print(md)
    print("targets:")
    print("\n".join(lines(doc["targets"])))
    print(
        f"wrote {', '.join(str(p) for p in paths)}, {out / (s['name'] + '.md')}"
        + (f", {len(doc.get('plots', []))} plots" if doc.get("plots") else "")
        + f" in {doc['wall_time_s']:.0f} s"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m bench``."""
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run_suite(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
