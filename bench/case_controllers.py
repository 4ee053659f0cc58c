"""Controllers on the same reference and start, interleaved in one process.

``mpc`` (reference linearization, ``--terminal none``), ``mpc-default`` (the certified terminal
set, reference linearization), ``mpc-previous`` (RTI with the certified set), ``nmpc``
(CasADi/IPOPT, else SciPy; fewer steps), ``generated`` (the C controller of ``mpc-default``'s
settings, timed from Python through its binding) and ``generated-c`` (the same steps, timed inside
C), ``plain-osqp`` (the baseline of :mod:`bench.plain_osqp`: the QP of ``mpc``, same iterations),
``plain-osqp-precomputed`` (the same loop with the run's reference sampled before the loop),
``nmpc-plain`` (the CasADi+IPOPT baseline of :mod:`bench.plain_nmpc`, the problem of ``nmpc``).
Every row has its p50 as a ratio to ``plain-osqp``'s (``p50_over_plain_osqp``, same process,
interleaved); ``plain-osqp`` and ``nmpc-plain`` carry their agreement with ``mpc`` and ``nmpc``
(``agreement``). Controllers that cannot be built here are reported as skipped.
"""

from __future__ import annotations

import importlib.util

import numpy as np

from qpmpc import MPCConfig, TrackingMPC, get_scenario

from .closed_loop import Run, interleave
from .options import CONTROLLER_NAMES
from .plain_osqp import PlainOSQPController
from .stats import summary

#: The linearization of ``mpc``, ``mpc-default`` and ``generated``, named rather than taken from
#: the project's default (which may become ``"previous"``, issue 17 item 6): ``mpc`` solves the QP
#: of ``plain-osqp``, and the figures stay comparable across runs.
REF = "reference"
#: Every controller key of the JSON contract, in report order.
CONTROLLERS = CONTROLLER_NAMES
STAGES = ("reference", "linearize", "qp_update", "solve", "post", "total")


def scenario_setup(name: str, horizon: int) -> tuple[dict, object, tuple]:
    """``(config kwargs, reference, start pose)`` of a named scenario at ``horizon``."""
    scen = get_scenario(name)
    return {**scen.config, "horizon": horizon}, scen.reference(), tuple(scen.pose0)


def nmpc_backend() -> str:
    """``"casadi"`` (IPOPT) when CasADi is installed, else ``"scipy"``."""
    return "casadi" if importlib.util.find_spec("casadi") else "scipy"


def codegen_available() -> str | None:
    """``None`` if :mod:`qpmpc.codegen` can build controllers here, else why not."""
    if importlib.util.find_spec("qpmpc.codegen") is None:
        return "qpmpc.codegen is not in this checkout"
    try:
        from qpmpc.codegen.build import compiler

        compiler()
    except Exception as exc:
        return f"no C build: {exc}"
    return None


def _factories(
    cfg_kw: dict, reference, names: list[str], log, run_steps: int = 0
) -> tuple[dict, dict]:
    """Controller builders by name, and the reasons for the ones that are skipped."""
    cfg_none = MPCConfig.from_terminal("none", **cfg_kw)
    cfg_default = MPCConfig(**cfg_kw)
    make = {
        "mpc": lambda: TrackingMPC(cfg_none.replace(linearization=REF), reference),
        "mpc-default": lambda: TrackingMPC(cfg_default.replace(linearization=REF), reference),
        "mpc-previous": lambda: TrackingMPC(
            cfg_default.replace(linearization="previous"), reference
        ),
        "plain-osqp": lambda: PlainOSQPController(cfg_none, reference),
        "plain-osqp-precomputed": lambda: PlainOSQPController(
            cfg_none, reference, precomputed=run_steps + 1
        ),
    }
    skipped = {}
    if "nmpc" in names:
        from qpmpc import NonlinearMPC

        backend = nmpc_backend()
        make["nmpc"] = lambda: NonlinearMPC(cfg_default, reference, backend=backend)
    if "nmpc-plain" in names:
        if importlib.util.find_spec("casadi") is None:
            skipped["nmpc-plain"] = "CasADi is not installed (pip install 'qpmpc[nmpc]')"
        else:
            from .plain_nmpc import PlainCasadiNMPC

            make["nmpc-plain"] = lambda: PlainCasadiNMPC(cfg_default, reference)
    if "generated" in names or "generated-c" in names:
        why = codegen_available()
        if why is None:

            def gen():
                from qpmpc import codegen

                mpc = TrackingMPC(cfg_default, reference, linearization=REF)
                # Generated, built (or found in the build cache) and loaded.
                return codegen.cached_controller(mpc, prefix="benchgen", timing=True)

            make["generated"] = gen
        else:
            skipped["generated"] = skipped["generated-c"] = why
            log(f"  generated, generated-c skipped: {why}")
    return make, skipped


def agreement(a, b) -> dict:
    """How equal two closed loops are over the steps both ran: largest command difference, and
    the fraction of steps with equal solver iterations."""
    K = min(a.k, b.k)
    du = np.abs(a.command[:K] - b.command[:K])
    return {
        "versus": b.name,
        "steps": K,
        "max_command_difference": float(du.max()) if K else None,
        "iterations_equal_fraction": float(np.mean(a.iterations[:K] == b.iterations[:K]))
        if K
        else None,
    }


def _ratios_and_agreement(rows: dict, by_name: dict, warmup: int) -> None:
    base = rows.get("plain-osqp", {}).get("p50_us")
    base_cpu = rows.get("plain-osqp", {}).get("cpu_p50_us")
    for row in rows.values():
        p50, cpu = row.get("p50_us"), row.get("cpu_p50_us")
        row["p50_over_plain_osqp"] = p50 / base if p50 and base else None
        if cpu and base_cpu:
            row["cpu_p50_over_plain_osqp"] = cpu / base_cpu
    for mine, theirs in (
        ("plain-osqp", "mpc"),
        ("plain-osqp-precomputed", "mpc"),
        ("nmpc-plain", "nmpc"),
    ):
        if mine in by_name and theirs in by_name:
            rows[mine]["agreement"] = agreement(by_name[mine], by_name[theirs])
    if "nmpc" in rows and "nmpc-plain" in rows and rows["nmpc-plain"].get("p50_us"):
        rows["nmpc"]["p50_over_nmpc_plain"] = rows["nmpc"]["p50_us"] / rows["nmpc-plain"]["p50_us"]
        cpu, cpu_plain = rows["nmpc"].get("cpu_p50_us"), rows["nmpc-plain"].get("cpu_p50_us")
        if cpu and cpu_plain:
            rows["nmpc"]["cpu_p50_over_nmpc_plain"] = cpu / cpu_plain


def run(
    scenario: str,
    horizon: int,
    steps: int,
    warmup: int,
    nmpc_steps: int,
    names: list[str],
    block: int,
    log=print,
) -> dict:
    """Run the selected controllers (``names``; ``plain-osqp`` always) interleaved.

    Returns ``{"controllers": {name: row}, "details": {...}, "runs": {name: Run}}`` where a row
    holds ``p50_us, p99_us, max_us`` of the step (wall time around ``step``, after ``warmup``
    steps), per-stage summaries, OSQP's own share, iterations and the closed-loop cost.
    """
    names = list(dict.fromkeys([*names, "plain-osqp"]))
    cfg_kw, reference, pose0 = scenario_setup(scenario, horizon)
    make, skipped = _factories(cfg_kw, reference, names, log, steps + warmup)
    runs = []
    for name in names:
        if name == "generated-c" or name in skipped:
            continue
        if name not in make:
            skipped[name] = "unknown controller"
            continue
        n = nmpc_steps if name.startswith("nmpc") else steps
        r = Run(name, make[name], n + warmup, pose0)
        log(f"  building {name} ...")
        try:
            r.start()
        except Exception as exc:
            skipped[name] = f"could not be built: {type(exc).__name__}: {exc}"
            log(f"  {name} skipped: {skipped[name]}")
            continue
        runs.append(r)
    dt = cfg_kw.get("dt", 0.1)
    log(f"  stepping {', '.join(r.name for r in runs)} in turns ({block}-step blocks)")
    interleave(runs, dt, block=block, log=log)
    cost_steps = min(r.k for r in runs)
    cfg = MPCConfig(**cfg_kw)
    rows: dict[str, dict] = {}
    by_name = {r.name: r for r in runs}
    for r in runs:
        row = summary(r.step_us, warmup)
        row["steps_timed"] = row.pop("n")
        row["cpu_p50_us"] = summary(r.cpu_us, warmup)["p50_us"]
        row["stages"] = {s: summary(a, warmup) for s, a in r.stage_us.items()}
        frac = 1.0 - r.osqp_us[warmup:] / r.step_us[warmup:]
        row["outside_osqp_fraction_p50"] = (
            float(np.nanmedian(frac)) if np.any(np.isfinite(frac)) else None
        )
        row["osqp_own"] = summary(r.osqp_us, warmup)
        row["iterations_p50"] = float(np.median(r.iterations[warmup : r.k])) if r.k else None
        row["fallbacks"] = int(r.fallback[: r.k].sum())
        row["closed_loop_cost"] = r.cost(reference, cfg, cost_steps)
        row["cost_steps"] = cost_steps
        if r.error:
            row["error"] = r.error
        rows[r.name] = row
    gen = by_name.get("generated")
    # The binding reports the C-side time of the whole step as "c_total" ("total" is the call
    # from Python); older bindings had only the C stages, with the C total as "total".
    c_key = "c_total" if gen is not None and "c_total" in gen.stage_us else "total"
    if gen is not None and c_key in gen.stage_us:
        c = summary(gen.stage_us[c_key], warmup)
        c["steps_timed"] = c.pop("n")
        c["closed_loop_cost"] = rows["generated"]["closed_loop_cost"]
        c["cost_steps"] = cost_steps
        c["note"] = f"the generated controller's steps timed inside C (its {c_key!r} stage)"
        rows["generated-c"] = c
    _ratios_and_agreement(rows, by_name, warmup)
    for name in CONTROLLERS:
        if name not in rows:
            rows[name] = {
                "p50_us": None,
                "p99_us": None,
                "max_us": None,
                "skipped": skipped.get(name, "not selected"),
            }
    details = {
        "scenario": scenario,
        "horizon": horizon,
        "dt": dt,
        "steps": steps,
        "warmup": warmup,
        "nmpc_steps": nmpc_steps,
        "nmpc_backend": nmpc_backend() if "nmpc" in by_name else None,
        "block": block,
        "timing": "wall time around step() from Python; generated-c: inside C",
    }
    return {"controllers": rows, "details": details, "runs": by_name}
