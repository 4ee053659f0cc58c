"""Step 2 of 3 (build): compile a generated project with the system C compiler.

Argument lists only (no shell), no network. The shared library is what
:func:`~qpmpc.codegen.load` opens; the driver is the C test/bench program. Projects can also be
built with their own Makefile or CMakeLists.txt.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
from pathlib import Path

from .errors import CodegenError
from .generate import GeneratedProject

#: Flags of every compile: optimised, strict C99, warnings are errors.
CFLAGS = ("-O2", "-std=c99", "-Wall", "-Wextra", "-Werror")
#: Flags of OSQP's generated sources (same optimisation, its warnings silenced).
OSQP_CFLAGS = ("-O2", "-std=c99", "-w")


def cache_dir() -> Path:
    """``$QPMPC_CACHE_DIR/codegen``, else ``$XDG_CACHE_HOME/qpmpc/codegen`` (``~/.cache``)."""
    base = os.environ.get("QPMPC_CACHE_DIR")
    if base:
        return Path(base) / "codegen"
    xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(xdg) / "qpmpc" / "codegen"


def compiler() -> str:
    """The C compiler: ``$CC``, else ``cc``/``gcc``/``clang`` on the PATH."""
    for cand in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand)  # type: ignore[return-value]
    raise CodegenError("no C compiler found (set CC or install cc/gcc/clang)")


def _sources(project: GeneratedProject) -> tuple[list[str], list[str]]:
    """``(OSQP's library sources, ours + OSQP's generated workspace)``."""
    d, p = project.directory, project.prefix
    osqp = sorted(str(x) for x in (d / "src").glob("*.c"))
    return osqp, [str(d / f"{p}_osqp_workspace.c"), str(d / f"{p}_data.c"), str(d / f"{p}_step.c")]


def _osqp_objects(project: GeneratedProject, cc: str, flags: list[str], objdir: Path) -> None:
    """Compile OSQP's library sources into ``objdir``, reusing the objects of an identical
    earlier compile (same compiler, flags, sources and headers) from the user cache."""

    d = project.directory
    h = hashlib.sha256("\0".join([cc, *flags]).encode())
    files = sorted(d.glob("src/*.c")) + sorted(d.glob("inc/**/*.h")) + [d / "osqp_configure.h"]
    files += sorted(d.glob("*_osqp_rename.h"))
    for f in files:
        h.update(str(f.relative_to(d)).encode() + b"\0" + f.read_bytes())
    store = cache_dir() / "osqp-objects" / h.hexdigest()[:20]
    srcs = sorted(str(x) for x in (d / "src").glob("*.c"))
    names = [Path(x).with_suffix(".o").name for x in srcs]
    if all((store / n).is_file() for n in names):
        for n in names:
            shutil.copyfile(store / n, objdir / n)
        return
    _run([cc, *flags, "-fPIC", *_includes(project), "-c", *srcs], objdir)
    try:
        tmp = store.with_name(store.name + f".tmp{os.getpid()}")
        tmp.mkdir(parents=True, exist_ok=True)
        for n in names:
            shutil.copyfile(objdir / n, tmp / n)
        os.replace(tmp, store)
    except OSError:
        pass  # the cache is an optimisation only


def _includes(project: GeneratedProject) -> list[str]:
    d = project.directory
    return ["-I", str(d / "inc" / "public"), "-I", str(d / "inc" / "private"), "-I", str(d)]


def _run(cmd: list[str], cwd: Path) -> None:
    try:
        res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise CodegenError(f"cannot run the C compiler: {exc}") from None
    if res.returncode != 0:
        tail = (res.stderr or res.stdout).strip().splitlines()[-20:]
        raise CodegenError("C compilation failed:\n" + "\n".join(tail))


def build(
    project: GeneratedProject,
    driver: bool = False,
    extra_flags: tuple[str, ...] = (),
    output: str | os.PathLike | None = None,
) -> Path:
    """Compile ``project`` into its shared library (and the driver if ``driver``).

    Our sources compile with :data:`CFLAGS` (warnings are errors); OSQP's generated sources with
    :data:`OSQP_CFLAGS` (its code has warnings under ``-Wextra`` that are not ours to fix).

    Parameters
    ----------
    project : GeneratedProject
        From :func:`~qpmpc.codegen.generate`.
    driver : bool
        Also build the test/bench driver (``project.driver``, or ``output``).
    extra_flags : tuple of str
        Added to every compile and link (e.g. ``("-fsanitize=address,undefined", "-g")``).
    output : path, optional
        Where to write the driver; with ``driver`` and ``output`` only the driver is built.

    Returns
    -------
    Path
        The shared library, or the driver when ``driver`` and ``output`` are given.
    """
    cc = compiler()
    d = project.directory
    tag = (
        "build"
        if not extra_flags
        else "build-" + hashlib.sha1(" ".join(extra_flags).encode()).hexdigest()[:8]
    )
    objdir = d / tag
    objdir.mkdir(exist_ok=True)
    _, our_srcs = _sources(project)
    inc = _includes(project)
    _osqp_objects(project, cc, [*OSQP_CFLAGS, *extra_flags], objdir)
    _run([cc, *OSQP_CFLAGS, *extra_flags, "-fPIC", *inc, "-c", our_srcs[0]], objdir)
    _run([cc, *CFLAGS, *extra_flags, "-fPIC", *inc, "-c", *our_srcs[1:]], objdir)
    objs = sorted(str(x) for x in objdir.glob("*.o") if not x.name.endswith("_driver.o"))
    if not (driver and output is not None):
        _run(
            [
                cc,
                *extra_flags,
                "-shared",
                "-Wl,-Bsymbolic",
                *objs,
                "-o",
                str(project.library),
                "-lm",
            ],
            objdir,
        )
    if driver:
        exe = Path(output) if output is not None else project.driver
        drv = str(d / f"{project.prefix}_driver.c")
        _run([cc, *CFLAGS, *extra_flags, *inc, drv, *objs, "-o", str(exe), "-lm"], objdir)
        if output is not None:
            return exe
    return project.library
