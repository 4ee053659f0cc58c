"""OSQP's scratch arrays that are never live at the same time share one block of RAM.

OSQP's code generation gives every work array its own storage. Three groups of them are
scratch whose contents never outlive one phase of the solver (read in the vendored OSQP 1.x
sources, ``osqp_api.c``, ``auxil.c``, ``qdldl_interface.c``, ``qdldl.c``):

* the **factorization**'s work (QDLDL's ``iwork``, ``bwork``, ``fwork`` and the diagonal ``D``,
  of which the solves use only ``Dinv``): written and read inside ``QDLDL_factor`` only, which
  runs in ``osqp_update_data_mat``, in ``osqp_update_data_vec`` (a row that changes type) and in
  ``adapt_rho`` (inside ``osqp_solve``, after the iteration's termination test);
* the **iteration**'s temporaries: ``xz_tilde`` (the right-hand side, written in full by
  ``compute_rhs`` at the start of every iteration, dead after ``update_y``), the linear
  solve's ``bp`` and ``sol``, and the infeasibility tests' ``Atdelta_y``, ``Pdelta_x``,
  ``Adelta_x`` (each written before it is read, within one test);
* the **infeasibility certificates** of the solution, written at the end of a solve that
  found the QP infeasible and read by no one in the generated controller (our QP is always
  feasible: free states, a box on the inputs, a soft terminal set).

One array is a copy of another: QDLDL's ``rho_inv_vec`` holds ``1 / rho_vec`` as the
workspace's ``rho_inv_vec`` does; both are refreshed from the same ``rho_vec`` in
``osqp_update_rho``, the linear system's only when the constraint types changed, which is the
only time ``rho_vec`` can change outside ``osqp_update_rho`` (the division of the float build
rounds the same either way). :data:`ALIASES` points the first at the second (when their
exported values agree).

Not pooled, because they are live across a factorization or swapped with other vectors by
pointer: ``x``/``x_prev``, ``z``/``z_prev``, ``delta_y`` and the data's ``l``/``u`` (swapped in
``osqp_solve`` and ``osqp_update_data_vec``), ``delta_x`` and ``Ax``/``Px``/``Aty`` (read by the
final termination test and rho estimate after a rho update in the last iteration).

:func:`pool_arrays` removes their definitions from ``PREFIX_osqp_workspace.c`` and declares one
``static union`` with a member structure per group, so the block is as large as the largest
group; the structures' initializers point into it. The results are unchanged bit for bit (the
tests compare the generated controller with the Python one, and the firmware with both).
"""

from __future__ import annotations

import re
from pathlib import Path

from .errors import CodegenError

#: Member structure of the union -> the workspace arrays (names after the prefix) it holds.
GROUPS = {
    "factor": ("linsys_iwork", "linsys_bwork", "linsys_fwork", "linsys_D"),
    "iterate": (
        "work_xz_tilde_val",
        "linsys_bp",
        "linsys_sol",
        "work_Atdelta_y_val",
        "work_Pdelta_x_val",
        "work_Adelta_x_val",
    ),
    "certificate": ("sol_prim_inf_cert", "sol_dual_inf_cert"),
}


#: Array -> the array of the same values it becomes (names after the prefix).
ALIASES = {"linsys_rho_inv_vec": "work_rho_inv_vec_val"}


def _definition(text: str, name: str) -> re.Match | None:
    """The file-scope definition of ``name`` (``TYPE name[K];`` or with an initializer)."""
    pattern = rf"^(\w+)[ \t]+{name}\[(\d+)\](?:;| = \{{.*?^\}};)[ \t]*\n"
    return re.search(pattern, text, re.M | re.S)


def pool_arrays(project_dir: Path, prefix: str, single: bool = False) -> dict[str, int]:
    """Put the scratch arrays of ``PREFIX_osqp_workspace.c`` into one union; returns
    ``{"arrays": count, "bytes_saved": ...}``: bytes of the definitions removed minus the
    union's, with 4-byte integers (OSQP's ``int`` on the Cortex-M builds) and 8-byte reals (4
    with ``single``); the firmware's ``nm`` shows the same figure."""
    path = Path(project_dir) / f"{prefix}_osqp_workspace.c"
    text = path.read_text()
    real = 4 if single else 8
    sizes = {"OSQPFloat": real, "QDLDL_float": real, "OSQPInt": 4, "QDLDL_int": 4}
    sizes["QDLDL_bool"] = 4
    members: dict[str, list[str]] = {}
    removed = 0
    group_bytes: dict[str, int] = {}
    for group, shorts in GROUPS.items():
        for short in shorts:
            name = f"{prefix}_osqp_{short}"
            m = _definition(text, name)
            if m is None:
                continue  # not exported in this embedded mode
            ctype, count = m.group(1), int(m.group(2))
            text = text[: m.start()] + text[m.end() :]
            uses = re.compile(rf"(?<![\w.]){name}\b(?!\[)")
            text, n = uses.subn(f"{prefix}_osqp_pool.{group}.{short}", text)
            if n == 0:
                raise CodegenError(f"{name} is defined but never referenced in {path.name}")
            members.setdefault(group, []).append(f"    {ctype} {short}[{count}];")
            size = sizes.get(ctype, 8) * count
            removed += size
            group_bytes[group] = group_bytes.get(group, 0) + size
    aliased, saved = _aliases(text, prefix, sizes)
    text = aliased
    if not members:
        path.write_text(text)
        return {"arrays": 0, "bytes_saved": saved}
    body = "\n".join(
        "  struct {\n" + "\n".join(lines) + f"\n  }} {group};" for group, lines in members.items()
    )
    union = (
        "\n/* qpmpc: OSQP's scratch arrays that are never live at once share this block "
        "(qpmpc.codegen.osqp_pool). */\n"
        f"static union {{\n{body}\n}} {prefix}_osqp_pool;\n"
    )
    includes = list(re.finditer(r"^#include[^\n]*\n", text, re.M))
    if not includes:
        raise CodegenError(f"no #include found in {path.name}")
    at = includes[-1].end()
    text = text[:at] + union + text[at:]
    path.write_text(text)
    arrays = sum(len(v) for v in members.values())
    return {"arrays": arrays, "bytes_saved": removed - max(group_bytes.values()) + saved}


def _aliases(text: str, prefix: str, sizes: dict[str, int]) -> tuple[str, int]:
    """``text`` with the :data:`ALIASES` applied where both arrays are exported with the same
    initial values; and the bytes saved."""
    saved = 0
    for short, target in ALIASES.items():
        name, other = f"{prefix}_osqp_{short}", f"{prefix}_osqp_{target}"
        a, b = _definition(text, name), _definition(text, other)
        if a is None or b is None:
            continue
        body = lambda m: m.group(0).split("=", 1)[-1]  # noqa: E731
        if a.group(2) != b.group(2) or body(a) != body(b):
            continue  # not the same numbers: keep both
        const = "const " if b.group(0).startswith("const ") else ""
        decl = f"extern {const}{b.group(1)} {other}[{b.group(2)}];\n"
        text = text[: a.start()] + decl + text[a.end() :]
        text = re.sub(rf"(?<![\w.]){name}\b(?!\[)", other, text)
        saved += sizes.get(a.group(1), 8) * int(a.group(2))
    return text, saved


def bound_accessors(project_dir: Path, prefix: str) -> None:
    """Append ``PREFIX_osqp_lower()`` / ``PREFIX_osqp_upper()`` to ``PREFIX_osqp_workspace.c``:
    the values of OSQP's current bound vectors, which ``osqp_update_data_vec`` swaps with
    other work vectors by pointer. A build whose step keeps the bounds in OSQP's own vectors
    (``PREFIX_SHARED_QP``) reaches them through these; other builds do not call them."""
    path = Path(project_dir) / f"{prefix}_osqp_workspace.c"
    text = path.read_text()
    if f"OSQPData {prefix}_osqp_data = " not in text:
        raise CodegenError(f"{path.name} defines no {prefix}_osqp_data")
    path.write_text(
        text
        + "\n/* qpmpc: OSQP's current bound vectors (osqp_update_data_vec swaps them). */\n"
        + f"OSQPFloat *{prefix}_osqp_lower(void);\nOSQPFloat *{prefix}_osqp_upper(void);\n"
        + f"OSQPFloat *{prefix}_osqp_lower(void) {{ return {prefix}_osqp_data.l->values; }}\n"
        + f"OSQPFloat *{prefix}_osqp_upper(void) {{ return {prefix}_osqp_data.u->values; }}\n"
    )
