"""Single precision: the generated C rewritten for ``float`` (FPUs without doubles, e.g.
Cortex-M4F).

The templates and tables are written in ``double``; :func:`to_single` turns a generated source
into its ``float`` twin: the type, every decimal floating constant (``0.5`` -> ``0.5f``, so no
expression is promoted to double), the ``<math.h>`` calls (``sin`` -> ``sinf``) and the
``DBL_*`` limits. String literals are left alone (printf formats). OSQP's ``use_float`` export
makes ``OSQPFloat`` a ``float`` but keeps double constants in its sources (``1.``, ``0.5``,
``c_absval``'s ``0.``): every ``float`` operand meeting one is promoted, so a Cortex-M4F would
call the soft-double library inside the solver; its copied sources get the same rewrite. The
tests build with ``-Wdouble-promotion -Werror`` and look for soft-double calls in the objects.
"""

from __future__ import annotations

import re

PRECISIONS = ("double", "single")
_STRING = re.compile(r'"(?:\\.|[^"\\\n])*"')
_LITERAL = re.compile(r"(?<![\w.])((?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])")
_MATH = (
    "sin",
    "cos",
    "tan",
    "atan2",
    "asinh",
    "fabs",
    "fmax",
    "fmin",
    "floor",
    "ceil",
    "log",
    "exp",
    "remainder",
    "nearbyint",
    "fmod",
    "sqrt",
    "pow",
)
_CALL = re.compile(r"\b(" + "|".join(_MATH) + r")\s*\(")


def _code_to_single(code: str) -> str:
    code = re.sub(r"\bdouble\b", "float", code)
    code = _LITERAL.sub(r"\1f", code)
    code = _CALL.sub(lambda m: m.group(1) + "f(", code)
    return re.sub(r"\bDBL_(MIN|MAX|EPSILON)\b", r"FLT_\1", code)


def to_single(text: str) -> str:
    """``text`` (C) with ``double`` arithmetic turned into ``float``; strings unchanged."""
    out, last = [], 0
    for m in _STRING.finditer(text):
        out.append(_code_to_single(text[last : m.start()]))
        out.append(m.group(0))
        last = m.end()
    out.append(_code_to_single(text[last:]))
    return "".join(out)


def convert_project(directory, ours) -> None:
    """Rewrite a generated project for ``float``: the files named in ``ours`` and OSQP's
    copied sources and headers (``src/*.c``, ``inc/**/*.h``, the exported workspace)."""
    from pathlib import Path

    d = Path(directory)
    files = [d / n for n in ours] + sorted(d.glob("src/*.c")) + sorted(d.glob("inc/**/*.h"))
    files += sorted(d.glob("*_osqp_workspace.[ch]"))
    for f in files:
        f.write_text(to_single(f.read_text()))


def check_precision(precision: str) -> str:
    """``precision`` if it is one of :data:`PRECISIONS`."""
    from .errors import CodegenError

    if precision not in PRECISIONS:
        raise CodegenError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    return precision
