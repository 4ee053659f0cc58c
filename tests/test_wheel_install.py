"""Code generation from a plain, non-editable install (issue 10).

The C templates live in the top-level ``codegen/`` folder, which ``[tool.setuptools.package-dir]``
maps into the package as ``qpmpc._codegen_data`` (no symlink). Here the working tree
(copied, so that no ``build/`` or ``*.egg-info`` is written into it and no stale build output
ships) is built into a wheel offline (no build isolation, no index); the wheel must hold every
file of ``codegen/`` as a real file with the same bytes. The wheel is then installed with
``pip install --target`` into a temporary directory, and a subprocess started in an unrelated
directory with only that directory on ``PYTHONPATH`` imports qpmpc from there (not from the
editable install), generates, compiles and loads a small controller and takes a step.
"""

import importlib.util
import json
import os
import re
import stat
import subprocess
import sys
import zipfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import pytest

from qpmpc.codegen import CodegenError
from qpmpc.codegen.build import compiler

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "codegen"
#: Where ``codegen/`` lands inside the installed package.
INSTALLED = "qpmpc/_codegen_data"
#: Top-level entries of the working tree that are not part of a build.
NOT_SOURCE = {
    ".git",
    ".venv",
    "venv",
    "build",
    "dist",
    "out",
    ".pytest_cache",
    ".ruff_cache",
    ".hypothesis",
    ".mypy_cache",
}


def _missing_prerequisite() -> str | None:
    try:
        compiler()
    except CodegenError as exc:
        return str(exc)
    if importlib.util.find_spec("pip") is None:
        return "pip is not installed in this environment"
    try:
        st = version("setuptools")
    except PackageNotFoundError:
        return "setuptools is not installed in this environment (it is in the 'test' extra)"
    builtin_bdist_wheel = tuple(int(x) for x in re.findall(r"\d+", st)[:2]) >= (70, 1)
    if not builtin_bdist_wheel and importlib.util.find_spec("wheel") is None:
        return f"setuptools {st} (< 70.1) builds wheels only with the wheel package, not installed"
    if not (DATA / "templates").is_dir():
        return f"no codegen/templates in {REPO} (not a source checkout)"
    return None


_MISSING = _missing_prerequisite()
pytestmark = pytest.mark.skipif(_MISSING is not None, reason=str(_MISSING))


def _data_files() -> dict[str, bytes]:
    """Every file of ``codegen/``, as its path inside the installed package."""
    files = {}
    for f in sorted(DATA.rglob("*")):
        if f.is_file() and "__pycache__" not in f.parts:
            files[f"{INSTALLED}/{f.relative_to(DATA).as_posix()}"] = f.read_bytes()
    return files


def _copy_tree(dest: Path) -> Path:
    """Copy the working tree (uncommitted changes included) without VCS, venv or build output
    (symlinks stay symlinks: a symlink that reached the wheel would show as one)."""
    import shutil

    def ignore(directory, names):
        skip = {n for n in names if n == "__pycache__" or n.endswith(".egg-info")}
        if Path(directory).resolve() == REPO:
            skip |= NOT_SOURCE & set(names)
        return skip

    shutil.copytree(REPO, dest, symlinks=True, ignore=ignore)
    return dest


def _pip(*args: str, cwd: Path) -> None:
    cmd = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input", *args]
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"{' '.join(cmd)} failed:\n{res.stdout[-3000:]}{res.stderr[-3000:]}"


# Run in the installed package, from an unrelated directory: generate, build, load, one step
# (and the same step by the installed Python controller, for the command).
_SCRIPT = r"""
import json, sys
from pathlib import Path

import numpy as np

import qpmpc
from qpmpc import ConstantTwist, MPCConfig, TrackingMPC
from qpmpc.codegen import build, generate, load
from qpmpc.codegen.generate import template_dir

out = Path(sys.argv[1])
cfg = MPCConfig.from_terminal("none", horizon=5)
ref = ConstantTwist(0.3, 0.3)
mpc = TrackingMPC(cfg, ref, prepare_terminal=False)
project = generate(mpc, out / "robot_c", prefix="robot", duration=2.0)
lib = build(project)
ctl = load(project, cfg, ref)
pose = np.array([-0.1, 0.1, -0.2])
res = ctl.step(pose, 0.0)
py = TrackingMPC(cfg, ref, prepare_terminal=False).step(pose, 0.0)
loaded = sorted({str(Path(m.__file__).resolve()) for n, m in list(sys.modules.items())
                 if n.split(".")[0] == "qpmpc" and getattr(m, "__file__", None)})
print(json.dumps({
    "qpmpc_file": str(Path(qpmpc.__file__).resolve()),
    "modules": loaded,
    "template_dir": str(template_dir().resolve()),
    "step_c": (project.directory / "robot_step.c").is_file(),
    "library": str(lib), "library_exists": lib.is_file(),
    "u": [float(x) for x in res.u], "u_python": [float(x) for x in py.u],
    "status": res.status, "fallback": bool(res.fallback),
    "v_max": cfg.v_max, "w_max": cfg.w_max,
}))
"""


def test_codegen_works_from_a_plain_wheel_install(tmp_path):
    src = _copy_tree(tmp_path / "src")
    dist = tmp_path / "dist"
    _pip("wheel", ".", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(dist), cwd=src)
    (wheel,) = dist.glob("qpmpc-*.whl")

    # Every file of codegen/ is in the wheel as a regular file with the same bytes.
    expected = _data_files()
    assert any(p.startswith(f"{INSTALLED}/templates/") and p.endswith(".in") for p in expected)
    with zipfile.ZipFile(wheel) as zf:
        infos = {i.filename: i for i in zf.infolist()}
        missing = sorted(set(expected) - set(infos))
        assert not missing, f"files of codegen/ not in the wheel (package-data?): {missing}"
        for name, data in expected.items():
            mode = infos[name].external_attr >> 16
            assert not stat.S_ISLNK(mode), f"{name} is a symlink in the wheel"
            assert zf.read(name) == data, f"{name} in the wheel differs from codegen/"
        assert "qpmpc/py.typed" in infos, "the PEP 561 marker qpmpc/py.typed is not in the wheel"
        licences = [n for n in infos if n.endswith(".dist-info/licenses/LICENSE")]
        assert licences, "LICENSE is not in the wheel's metadata"

    target = tmp_path / "target"
    _pip("install", "--no-deps", "--no-index", "--target", str(target), str(wheel), cwd=tmp_path)
    installed = target / INSTALLED
    assert installed.is_dir() and not installed.is_symlink()

    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env.update(
        PYTHONPATH=str(target),
        PYTHONNOUSERSITE="1",
        OPENBLAS_NUM_THREADS="1",
        QPMPC_CACHE_DIR=str(tmp_path / "cache"),
    )
    res = subprocess.run(
        [sys.executable, "-c", _SCRIPT, str(work)],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-4000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])

    root = target.resolve()
    assert Path(out["qpmpc_file"]).is_relative_to(root), out["qpmpc_file"]
    not_installed = [m for m in out["modules"] if not Path(m).is_relative_to(root)]
    assert not not_installed, f"qpmpc modules not from the install: {not_installed}"
    assert Path(out["template_dir"]) == (root / INSTALLED), out["template_dir"]
    assert out["step_c"] and out["library_exists"]
    assert Path(out["library"]).resolve().is_relative_to(work.resolve())

    v, w = out["u"]
    assert np.isfinite([v, w]).all()
    assert 0.0 <= v <= out["v_max"] and abs(w) <= out["w_max"], out["u"]
    assert out["status"] == "solved" and not out["fallback"], out
    np.testing.assert_allclose(out["u"], out["u_python"], rtol=0, atol=1e-6)


def test_sdist_holds_the_c_side_and_builds_the_same_wheel(tmp_path):
    """The sdist keeps the repository layout (``codegen/`` at the top, mapped by pyproject), and
    a wheel built from the unpacked sdist holds the templates as package data."""
    import tarfile

    src = _copy_tree(tmp_path / "src")
    code = "from setuptools import build_meta as b; import sys; print(b.build_sdist(sys.argv[1]))"
    res = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "sdist")],
        cwd=src,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    (sdist,) = (tmp_path / "sdist").glob("qpmpc-*.tar.gz")
    with tarfile.open(sdist) as tf:
        if hasattr(tarfile, "data_filter"):  # Python >= 3.10.12 / 3.11.4
            tf.extractall(tmp_path / "unpacked", filter="data")
        else:  # pragma: no cover
            tf.extractall(tmp_path / "unpacked")
    (root,) = (tmp_path / "unpacked").iterdir()
    for f in (DATA / "templates").iterdir():
        assert (root / "codegen" / "templates" / f.name).read_bytes() == f.read_bytes(), f.name
    for name in ("LICENSE", "qpmpc/py.typed", "codegen/__init__.py"):
        assert (root / name).is_file(), f"{name} not in the sdist"
    dist = tmp_path / "dist"
    _pip("wheel", ".", "--no-deps", "--no-build-isolation", "--no-index", "-w", str(dist), cwd=root)
    (wheel,) = dist.glob("qpmpc-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
    expected = {p for p in _data_files() if p.endswith(".in")}
    assert expected <= names, sorted(expected - names)
