"""Atomic file output and checks of output paths.

Every file qpmpc writes goes through :func:`atomic_write`: the content is written to a temporary
file in the target's directory and moved over the target with :func:`os.replace`, so a crash or
an error mid-write leaves either the old file or the new one, never a half-written one.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from .errors import InputError


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path`` atomically.

    On an exception the temporary file is removed and ``path`` is left untouched. The parent
    directory is created if needed. The temporary name keeps ``path``'s suffix (matplotlib picks
    the format from it).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | Path, data: str | bytes) -> Path:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` atomically; returns ``path``."""
    path = Path(path)
    with atomic_path(path) as tmp:
        if isinstance(data, str):
            tmp.write_text(data, encoding="utf-8")
        else:
            tmp.write_bytes(data)
    return path


def atomic_save(path: str | Path, save: Callable[[Path], object]) -> Path:
    """Call ``save(tmp_path)`` (e.g. ``fig.savefig``) and move the result to ``path``."""
    path = Path(path)
    with atomic_path(path) as tmp:
        save(tmp)
    return path


def probe_writable(path: Path) -> None:
    """Create the directory ``path`` (and its parents) and write and remove a temporary file in
    it: the proof that files can be written there (permission bits are not trusted). Raises
    ``OSError`` if not."""
    path.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path, prefix=".qpmpc-write-test-")
    os.close(fd)
    os.unlink(tmp)


def check_output_file(
    path: str | Path, suffixes: tuple[str, ...], what: str = "output", error=InputError
) -> Path:
    """Check, before any work, that ``path`` can be written as a file ending in ``suffixes``.

    The suffix must match (case-insensitive); ``path`` must not be a directory; the nearest
    existing ancestor directory must be a writable directory (missing parents are created when
    the file is written). Raises ``error`` naming ``what``.
    """
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise error(f"{what} must end in {' or '.join(suffixes)}, got {str(p)!r}")
    if p.is_dir():
        raise error(f"{what} is a directory: {str(p)!r}")
    if p.exists() and not os.access(p, os.W_OK):
        raise error(f"{what} is not writable: {str(p)!r}")
    probe = p.parent
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise error(f"{what}: {str(probe)!r} is a file, cannot create {str(p)!r}")
    check_output_dir(p.parent, what, error=error)
    return p


def check_output_dir(path: str | Path, what: str = "output directory", error=InputError) -> Path:
    """Check that ``path`` is, or can be created as, a writable directory (nothing is created)."""
    p = Path(path)
    probe = p
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe != p and not probe.exists():
        raise error(f"{what}: no existing parent directory for {str(p)!r}")
    if not probe.is_dir():
        if probe == p:
            raise error(f"{what} must be a directory, got the file {str(p)!r}")
        raise error(f"{what}: {str(probe)!r} is a file, cannot create {str(p)!r}")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise error(f"{what}: directory {str(probe)!r} is not writable")
    return p


__all__ = ["atomic_path", "atomic_save", "atomic_write", "check_output_dir", "check_output_file"]
