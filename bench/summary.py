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
    out = [
        f"## Controllers ({d.get('scenario')}, N {d.get('horizon')}, {d.get('steps')} steps "
        f"after {d.get('warmup')} warm-up, interleaved in {d.get('block')}-step blocks; nmpc "
        f"({d.get('nmpc_backend')}) {d.get('nmpc_steps')} steps)",
        "",
        "| controller | step p50 / p99 / max [µs] | this p50 / plain-osqp p50 | thread CPU p50 "
        "[µs] (/ plain-osqp) | outside OSQP (p50) | iters p50 | fallbacks | closed-loop cost |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, row in c.items():
        if row.get("p50_us") is None:
            out.append(f"| {name} | skipped: {row.get('skipped', '?')} | | | | | | |")
            continue
        r = row.get("p50_over_plain_osqp")
        cpu, rc = row.get("cpu_p50_us"), row.get("cpu_p50_over_plain_osqp")
        frac = row.get("outside_osqp_fraction_p50")
        cost = row.get("closed_loop_cost")
        cpu_cell = "" if cpu is None else f"{cpu:.0f}" + ("" if rc is None else f" ({rc:.2f}x)")
        out.append(
            f"| {name} | {fmt_us(row)} | {'' if r is None else f'{r:.2f}x'} | {cpu_cell} | "
            f"{'' if frac is None else f'{100 * frac:.0f} %'} | "
            f"{row.get('iterations_p50', '')} | {row.get('fallbacks', '')} | "
            f"{'' if cost is None else f'{cost:.4f}'} |"
        )
    agree = [(n, r["agreement"]) for n, r in c.items() if r.get("agreement")]
    if agree:
        out += [""]
        for n, a in agree:
            out.append(
                f"- {n} vs {a['versus']} over {a['steps']} steps: largest command difference "
                f"{a['max_command_difference']:.1e}, equal iterations on "
                f"{100 * a['iterations_equal_fraction']:.0f} % of the steps"
            )
    nm = c.get("nmpc") or {}
    if nm.get("p50_over_nmpc_plain") is not None:
        out.append(
            f"- nmpc / nmpc-plain p50: {nm['p50_over_nmpc_plain']:.2f}x (thread CPU "
            f"{nm.get('cpu_p50_over_nmpc_plain', float('nan')):.2f}x)"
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


_SHORT = {
    "osqp_scaling": "scaling",
    "osqp_factorization": "factor",
    "osqp_solves": "solves",
    "osqp_termination": "termination",
    "osqp_other": "OSQP other",
    "ours": "ours (C)",
    "interpreter": "interpreter",
    "numpy": "numpy",
    "casadi_ipopt": "casadi/ipopt",
    "libm": "libm",
    "other": "other",
}


def _instructions(doc: dict) -> list[str]:
    d = doc.get("instructions")
    if not d:
        return []
    if "skipped" in d:
        return ["## Instructions per step (callgrind)", "", f"Skipped: {d['skipped']}"]
    groups = d["groups"]
    out = [
        f"## Instructions per step (callgrind; mean over steps {d['warmup']}.."
        f"{d['warmup'] + d['steps'] - 1} of the closed loop; k = 1000 instructions)",
        "",
        "| case | step | total [k] | "
        + " | ".join(_SHORT.get(g, g) for g in groups)
        + " | iters/step | wall p50 [µs] |",
        "|---|---|---|" + "---|" * len(groups) + "---|---|",
    ]
    for case in d["cases"]:
        label = f"{case['scenario']}, terminal {case['terminal']}"
        for key in ("c_step", "python_step", "plain_osqp"):
            r = case.get(key)
            if r is None:
                continue
            if "instructions_per_step" not in r:
                out.append(f"| {label} | {key} | {r.get('error') or r.get('skipped')} |")
                continue
            sp = r["split_per_step"]
            cells = " | ".join(f"{sp[g] / 1e3:.0f}" if sp[g] else "" for g in groups)
            wall = r.get("wall_p50_us")
            out.append(
                f"| {label} | {key} | {r['instructions_per_step'] / 1e3:.0f} | {cells} | "
                f"{r['iterations_per_step']:.1f} | {'' if wall is None else f'{wall:.0f}'} |"
            )
    if d.get("python_skipped"):
        out += ["", f"Python step: {d['python_skipped']}"]
    return out


def markdown(doc: dict) -> str:
    """The whole summary."""
    parts = [f"# qpmpc benchmark `{doc.get('name')}` ({doc.get('mode')} mode)", ""]
    parts += _machine(doc.get("machine", {})) + [""]
    parts += ["## Targets", "", *(f"- {x.strip()}" for x in lines(doc.get("targets", []))), ""]
    for sec in (_controllers, _reference, _horizon, _loop, _backends, _startup, _instructions):
        body = sec(doc)
        if body:
            parts += body + [""]
    notes = doc.get("notes", [])
    if notes:
        parts += ["## Notes", "", *(f"- {n}" for n in notes), ""]
    return "\n".join(parts)
