"""The markdown summary of a suite run (``bench/results/<name>.md``)."""

from __future__ import annotations

from .stats import fmt_us, ratio
from .targets import lines

STAGES = ("reference", "linearize", "qp_update", "solve", "post", "total")


def _machine(m: dict) -> list[str]:
    v = m.get("versions", {})
    libs = ", ".join(f"{k} {x}" for k, x in v.items() if x)
    return [
        f"- {m.get('date')}, {m.get('cpu_model')}, {m.get('cores')} cores "
        f"({m.get('usable_cores')} usable), {m.get('platform')}, Python {m.get('python')}",
        f"- {libs}",
        f"- load average before {m.get('load_before')}, after {m.get('load_after')}",
    ]


def _controllers(doc: dict) -> list[str]:
    c, d = doc.get("controllers", {}), doc.get("controllers_details", {})
    base = (c.get("plain-osqp") or {}).get("p50_us")
    out = [
        f"## Controllers ({d.get('scenario')}, N {d.get('horizon')}, {d.get('steps')} steps "
        f"after {d.get('warmup')} warm-up, interleaved in {d.get('block')}-step blocks; nmpc "
        f"({d.get('nmpc_backend')}) {d.get('nmpc_steps')} steps)",
        "",
        "| controller | step p50 / p99 / max [µs] | plain OSQP p50 / this p50 | outside OSQP "
        "(p50) | OSQP iters p50 | fallbacks | closed-loop cost |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, row in c.items():
        if row.get("p50_us") is None:
            out.append(f"| {name} | skipped: {row.get('skipped', '?')} | | | | | |")
            continue
        r = ratio(base, row["p50_us"])
        frac = row.get("outside_osqp_fraction_p50")
        cost = row.get("closed_loop_cost")
        out.append(
            f"| {name} | {fmt_us(row)} | {'' if r is None else f'{r:.2f}x'} | "
            f"{'' if frac is None else f'{100 * frac:.0f} %'} | "
            f"{row.get('iterations_p50', '')} | {row.get('fallbacks', '')} | "
            f"{'' if cost is None else f'{cost:.4f}'} |"
        )
    out += ["", "Per stage (p50 / p99 / max [µs]):", ""]
    out.append("| controller | " + " | ".join(STAGES) + " |")
    out.append("|---|" + "---|" * len(STAGES))
    for name, row in c.items():
        st = row.get("stages") or {}
        if st:
            out.append(f"| {name} | " + " | ".join(fmt_us(st.get(s)) for s in STAGES) + " |")
    return out


def _horizon(doc: dict) -> list[str]:
    rows = doc.get("horizon_scaling", [])
    if not rows:
        return []
    ref = next((r["p50_us"] for r in rows if r["horizon"] == 20), None)
    out = [
        "## Horizon scaling (mpc-default)",
        "",
        "| N | step p50 / p99 / max [µs] | p50 / p50 at N 20 | OSQP iters p50 |",
        "|---|---|---|---|",
    ]
    for r in rows:
        q = ratio(r.get("p50_us"), ref)
        out.append(
            f"| {r['horizon']} | {fmt_us(r)} | {'' if q is None else f'{q:.2f}'} | "
            f"{r.get('iterations_p50')} |"
        )
    return out


def _loop(doc: dict) -> list[str]:
    rows = doc.get("realtime_loop", [])
    if not rows:
        return []
    out = [
        "## Fixed-rate loop (wall clock, circle, budget 50 % of T)",
        "",
        "| rate | plant | ticks | jitter p50 / p99 / max [µs] | compute p50 / p99 / max [µs] | "
        "deadline misses | overruns | capped solves |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['rate_hz']:g} Hz | {r['plant']} | failed: {r['error']} |")
            continue
        out.append(
            f"| {r['rate_hz']:g} Hz | {r['plant']} | {r['ticks']} | {fmt_us(r['jitter'])} | "
            f"{fmt_us(r['compute'])} | {r['deadline_misses']} | {r['overruns']} | "
            f"{r['iteration_limit']} |"
        )
    return out


def _backends(doc: dict) -> list[str]:
    b = doc.get("qp_backends")
    if not b:
        return []
    out = [
        f"## QP backends ({b['qps']} QPs of mpc-default, {b['variables']} variables, "
        f"{b['rows']} rows; objective gap to {b['reference_solver']})",
        "",
        "| solver | time p50 / p99 / max [µs] | |gap| p50 | |gap| max | max violation | failures |",
        "|---|---|---|---|---|---|",
    ]

    def g(r: dict, k: str) -> str:
        return "" if r.get(k) is None else f"{r[k]:.2g}"

    for s, r in b["solvers"].items():
        out.append(
            f"| {s} | {fmt_us(r)} | {g(r, 'objective_gap_abs_p50')} | "
            f"{g(r, 'objective_gap_abs_max')} | {g(r, 'violation_max')} | {r['failures']} |"
        )
    return out


def _reference(doc: dict) -> list[str]:
    r = doc.get("reference_window")
    if not r:
        return []
    out = [
        f"## Reference window (`horizon(t, {r['dt']:g}, {r['horizon']}, out)` alone)",
        "",
        "| reference | p50 / p99 / max [µs] |",
        "|---|---|",
    ]
    out += [f"| {k} | {fmt_us(v)} |" for k, v in r["kinds"].items()]
    return out


def _startup(doc: dict) -> list[str]:
    s = doc.get("startup")
    if not s:
        return []
    cold = s["cold"]
    out = [
        f"## Start-up ({s['scenario']}, N {s['horizon']}, fresh processes)",
        "",
        f"- cold: constructor {cold['constructor_s']:.2f} s ({cold.get('cells')} cells), "
        f"import {cold['import_s']:.2f} s",
    ]
    if s.get("warm"):
        w = s["warm"]
        out.append(
            f"- warm (on-disk set cache): constructor {w['constructor_s_median']:.3f} s "
            f"median, {w['constructor_s_max']:.3f} s max"
        )
    else:
        out.append("- no on-disk set cache in this checkout: cold only")
    return out


def markdown(doc: dict) -> str:
    """The whole summary."""
    parts = [f"# qpmpc benchmark `{doc.get('name')}` ({doc.get('mode')} mode)", ""]
    parts += _machine(doc.get("machine", {})) + [""]
    parts += ["## Targets", "", *(f"- {x.strip()}" for x in lines(doc.get("targets", []))), ""]
    for sec in (_controllers, _reference, _horizon, _loop, _backends, _startup):
        body = sec(doc)
        if body:
            parts += body + [""]
    notes = doc.get("notes", [])
    if notes:
        parts += ["## Notes", "", *(f"- {n}" for n in notes), ""]
    return "\n".join(parts)
