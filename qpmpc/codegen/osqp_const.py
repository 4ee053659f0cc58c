"""OSQP's exported arrays that never change at run time, declared ``const`` (flash, not RAM).

OSQP's code generation writes every array of the solver's workspace as mutable data, so on a
microcontroller all of it is copied into RAM at start-up. Many are constants of the problem's
structure: the sparsity patterns of P, A and the KKT matrix, the maps from P, A and rho into
the KKT values, QDLDL's elimination tree, column counts and fill-reducing permutation; in
embedded mode 1 ("vectors": no matrix update, no rho update) also the matrix values, the
factorization and the rho vectors. Those definitions get ``const`` (and the structure
initializers that point at them a cast: OSQP's structures hold non-const pointers, the code
only reads through them). A write through one of them would fault: the native tests run every
build with these arrays in read-only memory.

The pattern of QDLDL's factor ``L`` (``L_p``, ``L_i``) is a constant too: QDLDL's elimination
has no pivoting, so the pattern follows from the KKT pattern and the elimination tree alone,
but ``QDLDL_factor`` writes it again (the same numbers) on every factorization. The copied
``src/qdldl.c`` gets those three assignments taken out (:func:`fixed_factor_pattern`) and the
two arrays are read-only like the rest.
"""

from __future__ import annotations

import re
from pathlib import Path

from .errors import CodegenError

#: Read-only in both embedded modes (the structure of the problem and of its factorization).
STRUCTURE = (
    "data_P_csc_p",
    "data_P_csc_i",
    "data_A_csc_p",
    "data_A_csc_i",
    "linsys_P",
    "linsys_KKT_p",
    "linsys_KKT_i",
    "linsys_PtoKKT",
    "linsys_AtoKKT",
    "linsys_rhotoKKT",
    "linsys_etree",
    "linsys_Lnz",
    "linsys_L_p",
    "linsys_L_i",
)
#: Also read-only in mode 1: no matrix update, no refactorization, no rho update.
FIXED_MODEL = (
    "data_P_csc_x",
    "data_A_csc_x",
    "linsys_L_x",
    "linsys_D",
    "linsys_Dinv",
    "linsys_rho_inv_vec",
    "work_rho_vec_val",
    "work_rho_inv_vec_val",
    "work_constr_type_val",
)


#: The statements of OSQP 1.x's ``QDLDL_factor`` that write the pattern of ``L``.
PATTERN_WRITES = (
    "Lp[0] = 0; // First column starts at index zero",
    "Lp[i + 1] = Lp[i] + Lnz[i]; // cumsum, total at the end",
    "Li[tmpIdx] = k;",
)


def fixed_factor_pattern(project_dir: Path) -> None:
    """Take the writes of ``L``'s pattern out of the copied ``src/qdldl.c`` (each must be found
    once: another QDLDL is refused rather than left writing into read-only arrays)."""
    path = Path(project_dir) / "src" / "qdldl.c"
    text = path.read_text()
    for stmt in PATTERN_WRITES:
        if text.count(stmt) != 1:
            raise CodegenError(f"QDLDL_factor in {path.name} is not the expected one ({stmt!r})")
        text = text.replace(stmt, "/* qpmpc: L's pattern is the exported constant */")
    path.write_text(text)


def constant_arrays(project_dir: Path, prefix: str, mode: str) -> list[str]:
    """Declare the read-only arrays of ``PREFIX_osqp_workspace.c`` ``const``; returns their
    names. ``mode``: ``"matrices"`` or ``"vectors"``."""
    path = Path(project_dir) / f"{prefix}_osqp_workspace.c"
    text = path.read_text()
    names = STRUCTURE + (FIXED_MODEL if mode == "vectors" else ())
    done = []
    for short in names:
        name = f"{prefix}_osqp_{short}"
        define = re.compile(rf"^(\w+)(\s+){name}\[(\d+)\] = \{{", re.M)
        m = define.search(text)
        if m is None:
            continue  # not exported in this mode
        ctype = m.group(1)
        definition = f"const {ctype}{m.group(2)}{name}[{m.group(3)}] = {{"
        uses = re.compile(rf"(?<![\w\[])({name})\b(?!\[)")
        rest, n = uses.subn(rf"({ctype} *)\1", text[m.end() :])
        if n == 0:
            raise CodegenError(f"{name} is defined but never referenced in {path.name}")
        text = text[: m.start()] + definition + rest
        done.append(name)
    path.write_text(text)
    if f"{prefix}_osqp_linsys_L_i" in done:
        fixed_factor_pattern(project_dir)
    return done
