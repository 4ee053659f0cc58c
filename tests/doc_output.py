"""Examples in Markdown with the output they print: a ```python block followed by an ```output
block (only blank lines between) is run and its stdout compared with the output block.

In the output block ``...`` stands for any text (timings, long dicts) and every number is a
claim to the digits written: ``0.0007`` matches any printed number that rounds to it, i.e.
within half a unit of its last digit (``[0.00065, 0.00075]``; ``35`` means 34.5-35.5, ``1e-07``
means 0.5e-07-1.5e-07). Everything else must match literally, with any run of white space
matching any other.
"""

from __future__ import annotations

import contextlib
import io
import re
from decimal import Decimal

NUMBER = r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?"
_TOKEN = re.compile(rf"(?P<ellipsis>\.\.\.)|(?P<number>{NUMBER})|(?P<space>\s+)|(?P<char>.)", re.S)
_BLOCK = re.compile(r"```python\n(.*?)```(?:\s*?\n```output\n(.*?)```)?", re.S)


def examples(text: str) -> list[tuple[int, str, str | None]]:
    """``(line, code, expected output or None)`` of every ```python block of ``text``."""
    return [
        (text[: m.start()].count("\n") + 1, m.group(1), m.group(2)) for m in _BLOCK.finditer(text)
    ]


def half_unit(token: str) -> float:
    """Half a unit of the last written digit of the number ``token`` (``0.0007`` -> 5e-05)."""
    exp = Decimal(token.lstrip("+-")).as_tuple().exponent
    return 0.5 * 10.0 ** int(exp)


def check_output(actual: str, expected: str) -> None:
    """Raise ``AssertionError`` naming the difference unless ``actual`` matches ``expected``
    (module docstring)."""
    parts, numbers = [], []
    for m in _TOKEN.finditer(expected.strip()):
        if m.group("ellipsis"):
            parts.append(".*?")
        elif m.group("number"):
            parts.append(f"({NUMBER})")
            numbers.append(m.group("number"))
        elif m.group("space"):
            parts.append(r"\s+")
        else:
            parts.append(re.escape(m.group("char")))
    got = re.fullmatch("".join(parts), actual.strip(), re.S)
    if got is None:
        raise AssertionError(f"printed\n{actual}\ndoes not match the documented output\n{expected}")
    for want, have in zip(numbers, got.groups(), strict=True):
        if abs(float(have) - float(want)) > half_unit(want) * (1 + 1e-9):
            raise AssertionError(
                f"printed {have} where the documented output says {want} "
                f"(+-{half_unit(want):g})\nprinted\n{actual}"
            )


def run_example(code: str, name: str) -> str:
    """Execute ``code`` in a fresh namespace; returns what it printed."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(compile(code, name, "exec"), {})
    return buf.getvalue()
