"""Every public object of ``qpmpc`` documents itself: a docstring, and every parameter named in
it (numpydoc ``Parameters`` section or inline ``name`` with its unit/shape)."""

import enum
import inspect
import re

import pytest

import qpmpc

_SKIP_PARAMS = {"self", "cls", "args", "kwargs", "kwds"}


def _public():
    for name in qpmpc.__all__:
        obj = getattr(qpmpc, name)
        if inspect.isclass(obj) or inspect.isfunction(obj):
            yield name, obj


def _docs(obj) -> str:
    """The docstrings of ``obj``, its ``__init__`` and (classes) its bases."""
    if not inspect.isclass(obj):
        return inspect.getdoc(obj) or ""
    parts = []
    for klass in obj.__mro__:
        if klass.__module__.startswith("qpmpc"):
            parts += [
                klass.__doc__ or "",
                klass.__dict__.get("__init__", None).__doc__ or ""
                if "__init__" in klass.__dict__
                else "",
            ]
    return "\n".join(parts)


@pytest.mark.parametrize("name,obj", list(_public()), ids=[n for n, _ in _public()])
def test_public_object_documents_every_parameter(name, obj):
    doc = _docs(obj)
    assert doc.strip(), f"{name} has no docstring"
    if inspect.isclass(obj) and issubclass(obj, (enum.Enum, BaseException)):
        return
    target = obj.__init__ if inspect.isclass(obj) else obj
    try:
        sig = inspect.signature(target)
    except (TypeError, ValueError):
        return
    missing = [
        p
        for p in sig.parameters
        if p not in _SKIP_PARAMS and not p.startswith("_") and not re.search(rf"\b{p}\b", doc)
    ]
    assert not missing, f"{name}: undocumented parameter(s) {missing}"
