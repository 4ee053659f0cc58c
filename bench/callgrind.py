"""Instruction counts from callgrind: run a command under it and split the count by function group.

The split is exact, not sampled: callgrind runs with ``--separate-callers=K``, so every function
node carries its chain of ``K`` callers, and each node's own (exclusive) instructions go to one
group: the innermost OSQP *root* in its chain (:data:`ROOTS`: data scaling, factorization,
triangular solves, termination checks), else its *home* (OSQP's other code, our code, the Python
interpreter, numpy, libm, ...; libc and the loader take their caller's home). The groups
therefore sum to the total by construction, and :func:`split` checks that each root group equals
the inclusive cost of its root functions computed independently from the call arcs (a chain
deeper than ``K`` would show as a mismatch).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

#: OSQP functions whose whole subtree is one group (OSQP 1.x names, builtin QDLDL back end).
ROOTS = {
    "scale_data": "osqp_scaling",
    "unscale_data": "osqp_scaling",
    "update_linsys_solver_matrices_qdldl": "osqp_factorization",
    "update_linsys_solver_rho_qdldl": "osqp_factorization",
    "QDLDL_factor": "osqp_factorization",
    "solve_linsys_qdldl": "osqp_solves",
    "update_info": "osqp_termination",
    "check_termination": "osqp_termination",
}
#: Every group a split can report, in report order.
GROUPS = (
    "osqp_scaling",
    "osqp_factorization",
    "osqp_solves",
    "osqp_termination",
    "osqp_other",
    "ours",
    "interpreter",
    "numpy",
    "casadi_ipopt",
    "libm",
    "other",
)
#: Objects whose code is charged to the caller's group (allocation, copies, the loader).
_INHERIT = ("libc.so", "ld-linux", "libstdc++", "libgcc_s", "vgpreload", "libpthread")
#: Chain depth: OSQP's deepest path below a root is ~5 calls; the Python path to OSQP ~8.
SEPARATE_CALLERS = 24


def callgrind() -> str | None:
    """The ``valgrind`` executable, or ``None``."""
    return shutil.which("valgrind")


def run(cmd: list[str], out_file: Path, extra: list[str] = (), env=None, timeout=None):
    """Run ``cmd`` under callgrind (output ``out_file``); returns the ``CompletedProcess``."""
    vg = callgrind()
    if vg is None:
        raise RuntimeError("valgrind is not installed")
    full = [
        vg,
        "--tool=callgrind",
        f"--callgrind-out-file={out_file}",
        f"--separate-callers={SEPARATE_CALLERS}",
        *extra,
        *cmd,
    ]
    return subprocess.run(
        full, capture_output=True, text=True, check=False, env=env, timeout=timeout
    )


@dataclass
class Profile:
    """A parsed callgrind output: ``total`` instructions, and per function node (full name with
    its caller chain) its object, file, own instructions and outgoing calls' inclusive costs."""

    total: int = 0
    self_cost: dict = field(default_factory=lambda: defaultdict(int))
    call_cost: dict = field(default_factory=lambda: defaultdict(int))
    obj: dict = field(default_factory=dict)
    file: dict = field(default_factory=dict)


_NAMED = re.compile(r"^\((\d+)\)(?: (.*))?$")


def parse(path: Path) -> Profile:
    """Read a callgrind output file (name compression, ``positions: line`` or ``instr line``)."""
    prof = Profile()
    tables: dict[str, dict[str, str]] = {"ob": {}, "fl": {}, "fn": {}}
    kind_of = {
        "ob": "ob",
        "cob": "ob",
        "fl": "fl",
        "fi": "fl",
        "fe": "fl",
        "cfi": "fl",
        "cfl": "fl",
        "fn": "fn",
        "cfn": "fn",
    }
    npos = 1
    ob = fl = fn = ""
    in_call = False

    def name(kind: str, value: str) -> str:
        m = _NAMED.match(value)
        if not m:
            return value
        table = tables[kind_of[kind]]
        if m.group(2) is not None:
            table[m.group(1)] = m.group(2)
        return table.get(m.group(1), value)

    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            c = line[:1]
            if c.isdigit() or c in "+-*":
                parts = line.split()
                cost = int(parts[npos]) if len(parts) > npos else 0
                if in_call:
                    prof.call_cost[fn] += cost
                    in_call = False
                else:
                    prof.self_cost[fn] += cost
                continue
            key, _, value = line.rstrip("\n").partition("=")
            if key == "fn":
                fn = name("fn", value)
                prof.obj.setdefault(fn, ob)
                prof.file.setdefault(fn, fl)
            elif key in ("ob", "fl"):
                v = name(key, value)
                ob, fl = (v, fl) if key == "ob" else (ob, v)
            elif key in kind_of:
                name(key, value)
            elif key == "calls":
                in_call = True
            elif line.startswith("positions:"):
                npos = len(line.split()) - 1
            elif line.startswith(("summary:", "totals:")):
                prof.total = max(prof.total, int(line.split()[1]))
    return prof


def _chain(fn: str, prefix: str | None = None) -> list[str]:
    """Base names of a node and its callers, innermost first (recursion marks dropped;
    ``prefix``: the generated code's symbol prefix, removed so that ``P_scale_data`` is
    OSQP's ``scale_data``)."""
    names = [p for p in fn.split("'") if p and not p.isdigit()]
    if prefix:
        cut = prefix + "_"
        names = [n[len(cut) :] if n.startswith(cut) else n for n in names]
    return names


def _home_of_object(ob: str, fl: str, osqp_sources: str | None) -> str | None:
    """The group a function's own code belongs to from where it lives (``None``: inherit)."""
    base = os.path.basename(ob)
    if any(x in base for x in _INHERIT):
        return None
    if "libm.so" in base or "libm-" in base:
        return "libm"
    if "osqp" in ob and "ext_builtin" in base:
        return "osqp_other"
    if "/numpy/" in ob or "numpy.libs" in ob:
        return "numpy"
    if "casadi" in ob:
        return "casadi_ipopt"
    if osqp_sources is not None:  # a C program built with -g: OSQP's files vs ours
        return "osqp_other" if fl.startswith(osqp_sources) else "ours"
    if "python" in base or base.startswith("lib-dynload") or "lib-dynload" in ob:
        return "interpreter"
    if ob.endswith(".so") or ".so." in ob or ob == "???":
        return "other"
    return "interpreter"  # the Python executable itself


def split(prof: Profile, osqp_sources: str | None = None, prefix: str | None = None) -> dict:
    """Instructions by group (:data:`GROUPS`), and the check of each root group.

    ``osqp_sources``: for a C program compiled with ``-g``, the path prefix of OSQP's source
    files (every other file of the program is ours); ``prefix``: the symbol prefix of its OSQP
    functions (the generated code renames them ``PREFIX_name``). Returns ``{"total", "groups":
    {group: instructions}, "root_check": {group: [attributed, inclusive from arcs]}}``.
    """
    homes: dict[str, str | None] = {}
    for fn in prof.obj:
        chain = _chain(fn, prefix)
        base = chain[0] if chain else fn
        homes.setdefault(base, _home_of_object(prof.obj[fn], prof.file.get(fn, ""), osqp_sources))
    groups = dict.fromkeys(GROUPS, 0)
    for fn, cost in prof.self_cost.items():
        if not cost:
            continue
        chain = _chain(fn, prefix)
        g = next((ROOTS[n] for n in chain if n in ROOTS), None)
        if g is None:
            g = next((homes[n] for n in chain if homes.get(n)), None) or "other"
        groups[g] += cost
    check: dict[str, list[int]] = {}
    for fn in set(prof.self_cost) | set(prof.call_cost):
        chain = _chain(fn, prefix)
        if not chain or chain[0] not in ROOTS:
            continue
        if any(n in ROOTS for n in chain[1:]):  # inside another root: counted there
            continue
        g = ROOTS[chain[0]]
        check.setdefault(g, [groups[g], 0])[1] += prof.self_cost.get(fn, 0) + prof.call_cost.get(
            fn, 0
        )
    return {"total": sum(prof.self_cost.values()), "groups": groups, "root_check": check}
