"""The targets the suite reports (ratios within one run, N 20, figure8): which hold."""

from __future__ import annotations

from .stats import ratio


def _p50(doc: dict, name: str) -> float | None:
    return (doc.get("controllers", {}).get(name) or {}).get("p50_us")


def _horizon_p50(doc: dict, N: int) -> float | None:
    for row in doc.get("horizon_scaling", []):
        if row.get("horizon") == N:
            return row.get("p50_us")
    return None


def _c_instructions(doc: dict, scenario: str, terminal: str = "default") -> float | None:
    for case in (doc.get("instructions") or {}).get("cases", []):
        if case["scenario"] == scenario and case["terminal"] == terminal:
            return (case.get("c_step") or {}).get("instructions_per_step")
    return None


def _instr_window(doc: dict) -> str:
    """Which steps an instruction count is the mean over: the targets are whole-run figures
    (steps 20..599 of the 60 s scenario); a shorter window is mostly the start's transient."""
    d = doc.get("instructions") or {}
    if "steps" not in d:
        return ""
    w = d.get("warmup", 0)
    return f" (mean over steps {w}..{w + d['steps'] - 1}; the target is of steps 20..599)"


def evaluate(doc: dict) -> list[dict]:
    """``[{"target", "value", "limit", "holds"}]``; ``holds`` is ``None`` when not measured."""
    c = doc.get("controllers", {})
    nmpc_backend = doc.get("controllers_details", {}).get("nmpc_backend")
    ipopt = nmpc_backend == "casadi"
    out = []

    def add(target: str, value: float | None, limit: float, higher_is_better: bool) -> None:
        holds = None if value is None else (value >= limit if higher_is_better else value <= limit)
        out.append({"target": target, "value": value, "limit": limit, "holds": holds})

    add(
        "mpc (none) p50 <= 1.0x the plain OSQP loop's",
        ratio(_p50(doc, "mpc"), _p50(doc, "plain-osqp")),
        1.0,
        False,
    )
    add(
        "mpc-default p50 <= 1.15x the plain OSQP loop's",
        ratio(_p50(doc, "mpc-default"), _p50(doc, "plain-osqp")),
        1.15,
        False,
    )
    add(
        "project NMPC p50 <= 1.0x the plain CasADi+IPOPT NMPC's",
        ratio(_p50(doc, "nmpc"), _p50(doc, "nmpc-plain")) if ipopt else None,
        1.0,
        False,
    )
    add(
        "generated C step, figure8, default terminal: <= 900 k instructions per step"
        + _instr_window(doc),
        _c_instructions(doc, "figure8"),
        900e3,
        False,
    )
    add(
        "generated C step, circle, default terminal: <= 400 k instructions per step"
        + _instr_window(doc),
        _c_instructions(doc, "circle"),
        400e3,
        False,
    )
    for scenario, cap in (("figure8", 900e3), ("circle", 400e3)):
        add(
            f"generated C step as qpmpc codegen emits it (grid twists), {scenario}: "
            f"<= {cap / 1e3:.0f} k instructions per step" + _instr_window(doc),
            _c_instructions(doc, scenario, "grid"),
            cap,
            False,
        )
    frac = (c.get("mpc-default") or {}).get("outside_osqp_fraction_p50")
    add("mpc-default: time outside OSQP's update+solve <= 35 % of the step", frac, 0.35, False)
    add(
        "mpc-default >= 10x faster than the IPOPT NMPC",
        ratio(_p50(doc, "nmpc"), _p50(doc, "mpc-default")) if ipopt else None,
        10.0,
        True,
    )
    add(
        "generated >= 25x faster than the IPOPT NMPC",
        ratio(_p50(doc, "nmpc"), _p50(doc, "generated")) if ipopt else None,
        25.0,
        True,
    )
    add(
        "N 160 <= 6x N 20 (mpc-default, p50)",
        ratio(_horizon_p50(doc, 160), _horizon_p50(doc, 20)),
        6.0,
        False,
    )
    add(
        "generated >= 2.5x faster than mpc-default",
        ratio(_p50(doc, "mpc-default"), _p50(doc, "generated")),
        2.5,
        True,
    )
    return out


def lines(results: list[dict]) -> list[str]:
    """One printable line per target."""
    out = []
    for r in results:
        mark = {True: "HOLDS ", False: "MISSED", None: "n/a   "}[r["holds"]]
        val = "not measured" if r["value"] is None else f"{r['value']:.3g}"
        out.append(f"  [{mark}] {r['target']}: {val}")
    return out
