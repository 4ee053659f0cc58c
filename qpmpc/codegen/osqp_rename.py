"""OSQP's global symbols under the controller's prefix, so that two generated controllers link
into one program.

OSQP's generated solver defines ~135 global functions (``osqp_solve``, ``QDLDL_factor``,
``update_info``, ...) and two global tables with the same names in every export; a "vectors"
and a "matrices" build differ in the layout of the structures those functions take, so linking
two builds either fails or calls one build's code on the other's workspace. The export gets a
header ``PREFIX_osqp_rename.h`` of object-like macros (``#define osqp_solve PREFIX_osqp_solve``)
included at the end of OSQP's ``osqp_configure.h``, which every OSQP source and header includes
first (directly or through ``osqp.h``/``glob_opts.h``), so the project's Makefile, its
CMakeLists.txt and an integrator's own build of the same files all compile the prefixed names
without a flag. Our public header ``PREFIX.h`` includes no OSQP header: the macros stay out of
the integrator's code.

The names are read from the copied sources (file-scope definitions that are not ``static``),
not from a fixed list, so another OSQP version is renamed as well; the tests compare the list
with the compiled objects' symbol table.
"""

from __future__ import annotations

import re
from pathlib import Path

from .errors import CodegenError

_COMMENT = re.compile(r"/\*.*?\*/|//[^\n]*", re.S)
_LITERAL = re.compile(r'"(?:\\.|[^"\\\n])*"|\'(?:\\.|[^\'\\\n])*\'')
_TOKEN = re.compile(r"[A-Za-z_]\w*|\S")
_NOT_GLOBAL = {"static", "typedef", "extern"}
#: The line of ``osqp_configure.h`` that pulls the renames in (the digest and tests look for it).
MARK = "/* qpmpc: OSQP's global symbols carry the controller's prefix */"


def _tokens(text: str) -> list[str]:
    """C tokens of ``text`` without comments, literals and preprocessor lines."""
    text = _COMMENT.sub(" ", text)
    text = _LITERAL.sub(" 0 ", text)
    text = re.sub(r"\\\n", " ", text)
    text = "\n".join(ln for ln in text.splitlines() if not ln.lstrip().startswith("#"))
    return _TOKEN.findall(text)


def _skip_braces(tok: list[str], i: int) -> int:
    """Index after the ``}`` that closes the ``{`` at ``tok[i]``."""
    depth = 0
    for j in range(i, len(tok)):
        depth += {"{": 1, "}": -1}.get(tok[j], 0)
        if depth == 0:
            return j + 1
    raise CodegenError("unbalanced braces in OSQP's generated sources")


def _declared_name(decl: list[str]) -> str | None:
    """Name defined by a file-scope declaration ``decl`` (tokens up to ``;`` or a function
    body): a function's name before its first ``(``, else a variable's before ``=``/``[``."""
    if not decl or _NOT_GLOBAL & set(decl):
        return None
    if "(" in decl:
        i = decl.index("(")
        name = decl[i - 1] if i > 0 else ""
    else:
        stop = next((i for i, t in enumerate(decl) if t in ("=", "[")), len(decl))
        name = decl[stop - 1] if stop > 0 else ""
    return name if re.fullmatch(r"[A-Za-z_]\w*", name) else None


def global_names(source: str) -> list[str]:
    """Functions and variables defined with external linkage at file scope in ``source`` (C);
    prototypes (a ``(`` list ending in ``;``) define nothing and are skipped."""
    tok = _tokens(source)
    names: list[str] = []
    decl: list[str] = []
    i = 0
    while i < len(tok):
        t = tok[i]
        if t == "{":
            is_function = bool(decl) and decl[-1] == ")"
            i = _skip_braces(tok, i)
            if is_function:
                name = _declared_name(decl)
                if name:
                    names.append(name)
                decl = []
            else:  # initializer or struct/enum body: part of the declaration
                decl.append("{}")
            continue
        if t == ";":
            if not (decl and "(" in decl and decl[-1] == ")"):  # a prototype defines nothing
                name = _declared_name(decl)
                if name and "struct" not in decl[:1] and "enum" not in decl[:1]:
                    names.append(name)
            decl = []
        else:
            decl.append(t)
        i += 1
    return names


def osqp_globals(project_dir: Path) -> list[str]:
    """Sorted global names of OSQP's library sources (``src/*.c``) in a generated project."""
    found: set[str] = set()
    for f in sorted(Path(project_dir, "src").glob("*.c")):
        found.update(global_names(f.read_text()))
    return sorted(found)


def prefix_osqp_symbols(project_dir: Path, prefix: str) -> list[str]:
    """Write ``PREFIX_osqp_rename.h`` for OSQP's globals and include it from
    ``osqp_configure.h``; returns the renamed names (for the manifest)."""
    d = Path(project_dir)
    names = osqp_globals(d)
    if not names:
        raise CodegenError(f"no OSQP sources found in {d / 'src'}")
    ours = set()
    header = d / f"{prefix}_osqp_rename.h"
    for f in d.glob(f"{prefix}_*"):
        if f.suffix in (".c", ".h") and f != header:
            ours.update(re.findall(rf"\b{prefix}_\w+", f.read_text()))
    clash = sorted(n for n in names if f"{prefix}_{n}" in ours)
    if clash:
        raise CodegenError(f"prefixed OSQP names would clash with generated ones: {clash[:5]}")
    guard = f"{prefix.upper()}_OSQP_RENAME_H"
    lines = [
        f"/* OSQP's global symbols under the prefix {prefix}_ (generated by qpmpc; do not edit):",
        " * two generated controllers link into one program. Included by osqp_configure.h, which",
        " * every OSQP source includes; PREFIX.h includes no OSQP header. */",
        f"#ifndef {guard}",
        f"#define {guard}",
        *(f"#define {n} {prefix}_{n}" for n in names),
        "#endif",
        "",
    ]
    header.write_text("\n".join(lines))
    conf = d / "osqp_configure.h"
    text = conf.read_text()
    end = text.rfind("#endif")
    if end < 0:
        raise CodegenError(f"unexpected {conf.name}: no include guard")
    include = f'{MARK}\n#include "{prefix}_osqp_rename.h"\n\n'
    conf.write_text(text[:end] + include + text[end:])
    return names
