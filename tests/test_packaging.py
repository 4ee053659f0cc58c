"""Packaging metadata: the package list, the C data mapped into the package, the typing marker.

The wheel and sdist themselves are built in tests/test_wheel_install.py; here only what can be
read from the checkout and the current (editable) install, in well under a second.
"""

import sys
from pathlib import Path

import pytest

import qpmpc
from qpmpc.codegen.generate import template_dir

REPO = Path(__file__).resolve().parents[1]

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    tomllib = pytest.importorskip("tomli", reason="reading pyproject.toml on 3.10 needs tomli")


def _pyproject() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))


def test_the_listed_packages_are_the_packages_of_the_tree():
    """pyproject lists the packages (find cannot see the mapped data package): a subpackage
    added to qpmpc/ and not to the list would be missing from every wheel."""
    listed = set(_pyproject()["tool"]["setuptools"]["packages"])
    tree = {
        ".".join(p.parent.relative_to(REPO).parts)
        for p in (REPO / "qpmpc").rglob("__init__.py")
        if "__pycache__" not in p.parts
    }
    assert listed - {"qpmpc._codegen_data"} == tree
    assert _pyproject()["tool"]["setuptools"]["package-dir"] == {"qpmpc._codegen_data": "codegen"}


def test_no_symlink_reaches_the_c_side():
    assert not (REPO / "qpmpc" / "_codegen_data").exists(), "qpmpc/_codegen_data: no symlink"
    assert (REPO / "codegen" / "templates").is_dir()


@pytest.mark.skipif(
    not Path(qpmpc.__file__).resolve().is_relative_to(REPO / "qpmpc"),
    reason="qpmpc is not imported from this checkout (not an editable install of it)",
)
def test_an_editable_install_finds_the_templates_in_the_checkout():
    """One lookup, ``importlib.resources.files("qpmpc._codegen_data")``: in an editable install
    setuptools' finder maps it to the checkout's codegen/ (reinstall with ``pip install -e .``
    after pulling this change, or this fails)."""
    assert template_dir().resolve() == (REPO / "codegen").resolve()
    assert (template_dir() / "templates" / "step.c.in").is_file()


def test_typing_marker_licence_and_metadata():
    meta = _pyproject()["project"]
    assert (REPO / "qpmpc" / "py.typed").is_file()
    assert "py.typed" in _pyproject()["tool"]["setuptools"]["package-data"]["qpmpc"]
    assert meta["license"] == "MIT" and meta["license-files"] == ["LICENSE"]
    assert "MIT License" in (REPO / "LICENSE").read_text(encoding="utf-8")
    assert {"Homepage", "Source", "Issues", "Changelog"} <= set(meta["urls"])
    assert "Typing :: Typed" in meta["classifiers"]
