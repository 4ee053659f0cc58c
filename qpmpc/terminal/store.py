"""On-disk store of certified terminal-set cells, so that a second start does not rebuild them.

Owns the file format and its validation. One ``.npz`` file per twist cell under
``root/terminal-sets/<config hash>/``; the hash covers everything a set depends on except the
package and format versions (``dt``, ``Q``, ``P``, ``v_max``, ``w_max``, :class:`SetParams`), and
each file stores its full key (that configuration, the cell key, ``qpmpc.__version__`` and
:data:`FORMAT_VERSION`) which must match exactly on load. A file that cannot be read, has the
wrong shapes, non-finite numbers, another key or another version is *rejected* (never trusted; the
cell is rebuilt and the file replaced). Writes go to a temporary file in the same directory and
are moved into place with :func:`os.replace`, so readers never see a partial file; a directory
that cannot be written makes :meth:`TerminalSetStore.save` return ``False`` (the caller keeps the
set in memory). The default root is ``$QPMPC_CACHE_DIR``, else ``$XDG_CACHE_HOME/qpmpc``, else
``~/.cache/qpmpc``; ``QPMPC_TERMINAL_CACHE=off`` disables the store.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from .cell import CertifiedSet, SetParams, TwistCell

__all__ = ["FORMAT_VERSION", "SUBDIVIDED", "TerminalSetStore", "default_cache_root"]

#: Version of the file layout; bump when the stored fields change.
FORMAT_VERSION = 1

#: Marker entry of a cell that could not be certified and was split into four.
SUBDIVIDED = "subdivided"

_OFF = {"off", "0", "false", "no", "none", "disabled"}
_SCALARS = ("scale", "lam", "rho", "volume", "checked", "tau")


def default_cache_root() -> Path:
    """``$QPMPC_CACHE_DIR``, else ``$XDG_CACHE_HOME/qpmpc``, else ``~/.cache/qpmpc``."""
    if os.environ.get("QPMPC_CACHE_DIR"):
        return Path(os.environ["QPMPC_CACHE_DIR"])
    if os.environ.get("XDG_CACHE_HOME"):
        return Path(os.environ["XDG_CACHE_HOME"]) / "qpmpc"
    return Path.home() / ".cache" / "qpmpc"


def _package_version() -> str:
    from ..core.version import __version__

    return __version__


class RejectedFile(Exception):
    """A cache file that must not be used; ``reason`` is one of ``corrupt``, ``key``,
    ``version``, ``invalid`` (the only part of a rejection anyone sees: it is counted in
    :class:`~qpmpc.terminal.cache.CacheStats`)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class TerminalSetStore:
    """Certified cells on disk (module docstring), shared by processes and runs.

    Parameters
    ----------
    root : path-like
        Cache directory; files go to ``root/terminal-sets/``.
    version : str, optional
        Package version written into and required from every file (default
        ``qpmpc.__version__``; tests pass another one to make a file from "another version").
    """

    def __init__(self, root: str | os.PathLike, version: str | None = None) -> None:
        self.root = Path(root)
        self.version = version if version is not None else _package_version()

    def __repr__(self) -> str:
        return f"TerminalSetStore({str(self.root)!r})"

    @classmethod
    def from_env(cls) -> TerminalSetStore | None:
        """The default store, or ``None`` when ``QPMPC_TERMINAL_CACHE`` is ``off``."""
        if os.environ.get("QPMPC_TERMINAL_CACHE", "").strip().lower() in _OFF:
            return None
        return cls(default_cache_root())

    # ------------------------------------------------------------------ keys and paths
    @staticmethod
    def config_key(
        dt: float, Q: np.ndarray, P: np.ndarray, v_max: float, w_max: float, params: SetParams
    ) -> str:
        """Canonical JSON of everything a set depends on (floats as ``repr``, exact)."""
        doc = {
            "dt": repr(float(dt)),
            "Q": [repr(float(x)) for x in np.asarray(Q, float).ravel()],
            "P": [repr(float(x)) for x in np.asarray(P, float).ravel()],
            "v_max": repr(float(v_max)),
            "w_max": repr(float(w_max)),
            "params": {k: repr(v) for k, v in asdict(params).items()},
        }
        return json.dumps(doc, sort_keys=True, separators=(",", ":"))

    def file_key(self, config: str, cell_key: tuple[int, int, int]) -> str:
        """The key stored inside the file of ``cell_key`` for the configuration ``config``."""
        doc = {
            "config": config,
            "cell": [int(c) for c in cell_key],
            "version": self.version,
            "format": FORMAT_VERSION,
        }
        return json.dumps(doc, sort_keys=True, separators=(",", ":"))

    def path(self, config: str, cell_key: tuple[int, int, int]) -> Path:
        """File of one cell: ``root/terminal-sets/<sha256(config)[:24]>/L<l>_I<i>_J<j>.npz``."""
        digest = hashlib.sha256(config.encode()).hexdigest()[:24]
        lv, i, j = cell_key
        return self.root / "terminal-sets" / digest / f"L{lv}_I{i}_J{j}.npz"

    # ------------------------------------------------------------------ load
    def load(
        self, config: str, cell_key: tuple[int, int, int], cell: TwistCell, max_rows: int
    ) -> tuple[str, object]:
        """``("hit", entry)``, ``("missing", None)`` or ``("rejected:<reason>", None)``.

        ``entry`` is a :class:`CertifiedSet`, :data:`SUBDIVIDED` or ``None`` (a cell that could
        not be certified at the finest level). ``cell`` and ``max_rows`` are what the entry
        must match.
        """
        path = self.path(config, cell_key)
        if not path.is_file():
            return "missing", None
        try:
            entry = self._read(path, self.file_key(config, cell_key), cell, max_rows)
        except RejectedFile as exc:
            return f"rejected:{exc.reason}", None
        return "hit", entry

    def _read(self, path: Path, key: str, cell: TwistCell, max_rows: int) -> object:
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {name: z[name] for name in z.files}
        except Exception:  # any unreadable file (truncated zip, garbage, ...)
            raise RejectedFile("corrupt") from None
        stored = str(data.get("key", np.array(""))[()])
        if stored != key:
            try:
                doc = json.loads(stored)
            except ValueError:
                raise RejectedFile("corrupt") from None  # unreadable key
            want = json.loads(key)
            same = isinstance(doc, dict) and all(
                doc.get(k) == want[k] for k in ("version", "format")
            )
            raise RejectedFile("key" if same else "version")
        kind = str(data.get("kind", np.array(""))[()])
        if kind == SUBDIVIDED:
            return SUBDIVIDED
        if kind == "uncertified":
            return None
        if kind != "set":
            raise RejectedFile("invalid")  # unknown kind
        return _certified_set(data, cell, max_rows)

    # ------------------------------------------------------------------ save
    def save(self, config: str, cell_key: tuple[int, int, int], entry: object) -> bool:
        """Write ``entry`` (a :class:`CertifiedSet`, :data:`SUBDIVIDED` or ``None``) atomically;
        ``False`` when the directory cannot be written."""
        path = self.path(config, cell_key)
        arrays: dict[str, Any] = {"key": np.array(self.file_key(config, cell_key))}
        if isinstance(entry, CertifiedSet):
            arrays["kind"] = np.array("set")
            for name in ("H", "h", "K", "P_f", "vertices", "box", "extent"):
                arrays[name] = np.asarray(getattr(entry, name), float)
            c = entry.cell
            arrays["cell"] = np.array([c.v_lo, c.v_hi, c.w_lo, c.w_hi])
            arrays["scalars"] = np.array([float(getattr(entry, n)) for n in _SCALARS])
        else:
            arrays["kind"] = np.array(SUBDIVIDED if entry == SUBDIVIDED else "uncertified")
        tmp = None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.stem, suffix=".tmp")
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
            return True
        except OSError:
            if tmp is not None:
                try:
                    os.unlink(tmp)
                except OSError:
                    pass
            return False


def _certified_set(data: dict, cell: TwistCell, max_rows: int) -> CertifiedSet:
    """A :class:`CertifiedSet` from the arrays of a file, after checking shapes and numbers."""
    shapes = {"K": (2, 3), "P_f": (3, 3), "box": (3,), "extent": (3,), "cell": (4,)}
    shapes["scalars"] = (len(_SCALARS),)
    try:
        arr = {n: np.asarray(data[n], dtype=float) for n in (*shapes, "H", "h", "vertices")}
    except (KeyError, ValueError, TypeError):
        raise RejectedFile("invalid") from None  # a missing or non-numeric field
    for name, shape in shapes.items():
        if arr[name].shape != shape:
            raise RejectedFile("invalid")  # a field of another shape
    H, h, V = arr["H"], arr["h"], arr["vertices"]
    m = len(h)
    if H.shape != (m, 3) or h.shape != (m,) or not 4 <= m <= max_rows:
        raise RejectedFile("invalid")  # H, h shapes or row count
    if V.ndim != 2 or V.shape[1] != 3 or len(V) < 4:
        raise RejectedFile("invalid")  # vertices shape
    if not all(np.all(np.isfinite(a)) for a in arr.values()):
        raise RejectedFile("invalid")  # non-finite numbers
    if np.any(h <= 0) or np.abs(np.linalg.norm(H, axis=1) - 1).max() > 1e-9:
        raise RejectedFile("invalid")  # rows not unit, or the origin outside
    if np.any(V @ H.T > h * (1 + 1e-6) + 1e-12):
        raise RejectedFile("invalid")  # vertices outside the set
    if not np.array_equal(arr["cell"], [cell.v_lo, cell.v_hi, cell.w_lo, cell.w_hi]):
        raise RejectedFile("invalid")  # another cell
    sc = dict(zip(_SCALARS, arr["scalars"].tolist(), strict=True))
    return CertifiedSet(
        H=H,
        h=h,
        K=arr["K"],
        P_f=arr["P_f"],
        vertices=V,
        cell=cell,
        scale=sc["scale"],
        box=arr["box"],
        lam=sc["lam"],
        rho=sc["rho"],
        volume=sc["volume"],
        extent=arr["extent"],
        build_time_s=0.0,
        checked=int(sc["checked"]),
        tau=sc["tau"],
    )
