"""Robustness campaigns on Dask: run every spec of a :class:`~qpmpc.run.sweep_config.CampaignConfig`
(one Dask task per run), keep each finished run on disk as it arrives, resume from it, and write
the table, the summary and the plots.

Files in the output directory:

* ``campaign.json``: the configuration and its digest (a directory holds one campaign);
* ``runs.jsonl``: one line per finished run, appended as runs finish (the resume log);
* ``results.csv``: one row per run, ordered by run id (parameters and metrics);
* ``summary.json``: success rates and metric quantiles per controller and plant, the heat map;
* ``heatmap.png``, ``distributions.png`` (when matplotlib is installed).

``dask.distributed`` is imported only when a campaign runs on a cluster; ``workers=0`` runs the
specs serially in this process (same rows, same order).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import QpmpcError
from .sweep_checks import (
    check_campaign,
    check_controllers,
    check_output,
    check_references,
    code_revision,
)
from .sweep_config import AXES, CampaignConfig, expand_runs
from .sweep_run import METRIC_KEYS, execute_run

SWEEP_INSTALL_HINT = "campaigns on Dask need dask.distributed: pip install 'qpmpc[sweep]'"


def import_distributed():
    """The ``distributed`` module; :class:`QpmpcError` with the install hint if missing."""
    try:
        import distributed
    except ImportError:
        raise QpmpcError(SWEEP_INSTALL_HINT) from None
    return distributed


@dataclass
class CampaignResult:
    """What :func:`run_campaign` produced: ``rows`` by run id, the output ``paths``, the
    ``summary`` dict, ``executed`` (runs computed in this call) and ``wall_s``."""

    rows: list[dict]
    paths: dict
    summary: dict
    executed: int
    wall_s: float


# ---------------------------------------------------------------------------------- resume log
def _prepare_dir(cfg: CampaignConfig, out: Path) -> None:
    check_output(cfg, out)
    meta = out / "campaign.json"
    if not meta.exists():
        doc = {"digest": cfg.digest(), "config": cfg.to_dict()}
        meta.write_text(json.dumps(doc, indent=1, default=str))


def read_log(path: Path, n_runs: int) -> dict[int, dict]:
    """Finished runs of the ``runs.jsonl`` at ``path`` by run id, ids below ``n_runs`` only (a
    torn line is ignored)."""
    done: dict[int, dict] = {}
    if not path.exists():
        return done
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
            rid = int(rec["row"]["run_id"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
        if 0 <= rid < n_runs:
            done[rid] = rec
    return done


def _plain(x):
    if isinstance(x, (np.floating, float)):
        f = float(x)
        return f if math.isfinite(f) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


class _Log:
    """Appends finished runs to ``runs.jsonl``, one flushed line each."""

    def __init__(self, path: Path) -> None:
        torn = path.exists() and path.stat().st_size > 0 and not path.read_bytes().endswith(b"\n")
        self.f = path.open("a")
        if torn:  # a line cut by an interruption: start the next record on its own line
            self.f.write("\n")

    def write(self, rec: dict) -> dict:
        """Append ``rec``; return it as it reads back (plain JSON values, NaN as None)."""
        rec = {
            "row": {k: _plain(v) for k, v in rec["row"].items()},
            "wall_s": rec["wall_s"],
            "terminal_builds": rec["terminal_builds"],
        }
        self.f.write(json.dumps(rec) + "\n")
        self.f.flush()
        os.fsync(self.f.fileno())
        return rec

    def close(self) -> None:
        self.f.close()


# ---------------------------------------------------------------------------------- execution
def _serial(specs, cfg, log, on_done, stop_after):
    n = 0
    for spec in specs:
        if stop_after is not None and n >= stop_after:
            break
        rec = execute_run(spec, cfg.duration, cfg.success_bound, cfg.max_fallbacks, cfg.recalibrate)
        n += 1
        on_done(log.write(rec))
    return n


def _dask(specs, cfg, log, on_done, stop_after, client):
    distributed = import_distributed()
    digest = cfg.digest()
    futures = [
        client.submit(
            execute_run,
            spec,
            cfg.duration,
            cfg.success_bound,
            cfg.max_fallbacks,
            cfg.recalibrate,
            key=f"qpmpc-run-{digest}-{spec['run_id']}",
            pure=False,
        )
        for spec in specs
    ]
    n = 0
    try:
        for fut in distributed.as_completed(futures):
            rec = fut.result()
            n += 1
            on_done(log.write(rec))
            if stop_after is not None and n >= stop_after:
                break
    finally:
        for f in futures:
            if not f.done():
                f.cancel()
    return n


def _local_cluster(workers: int | None, processes: bool):
    distributed = import_distributed()
    n = workers or os.cpu_count() or 1
    # worker processes talk TCP on the loopback only; threads use the in-process transport.
    # The scheduler always serves HTTP (``dashboard_address=None`` only drops the Bokeh pages):
    # on port 8787 of every interface for a thread cluster; keep it on the loopback, any port.
    net = {"host": "127.0.0.1"} if processes else {}
    return distributed.LocalCluster(
        n_workers=n,
        threads_per_worker=1,
        processes=processes,
        dashboard_address="127.0.0.1:0",
        # A run's failure is recorded in its row; what distributed itself logs at ERROR is the
        # workers' heartbeats racing the scheduler's shutdown on a loaded machine: tracebacks
        # after a campaign that succeeded.
        silence_logs=logging.CRITICAL,
        **net,
    )


def run_campaign(
    cfg: CampaignConfig,
    out_dir: str | Path,
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    processes: bool = True,
    progress: Callable[[int, int], None] | None = None,
    stop_after: int | None = None,
    plots: bool = True,
) -> CampaignResult:
    """Run (or resume) a campaign into ``out_dir``.

    Parameters
    ----------
    cfg : CampaignConfig
        The campaign.
    out_dir : path
        Output directory; runs already in its ``runs.jsonl`` are not run again.
    workers : int or None
        ``0``: serial, in this process; ``None``: a ``LocalCluster`` with one worker per core;
        ``N``: a ``LocalCluster`` of ``N`` single-threaded workers.
    scheduler : str or None
        Address of an existing Dask scheduler (``tcp://host:8786``); overrides ``workers``.
    client : distributed.Client or None
        An existing client to use (overrides both).
    processes : bool
        Worker processes (default) or threads of this process for the ``LocalCluster``.
    progress : callable ``(done, total)`` or None
        Called after every finished run.
    stop_after : int or None
        Stop after this many runs (what an interruption leaves; for tests).
    plots : bool
        Write the PNGs (needs matplotlib; skipped silently without it).
    """
    t_wall = time.perf_counter()
    out = check_campaign(cfg, out_dir)
    _prepare_dir(cfg, out)
    specs = expand_runs(cfg)
    log_path = out / "runs.jsonl"
    done = read_log(log_path, len(specs))
    pending = [s for s in specs if s["run_id"] not in done]
    total = len(specs)
    count = [len(done)]

    def on_done(rec):
        done[int(rec["row"]["run_id"])] = rec
        count[0] += 1
        if progress is not None:
            progress(count[0], total)

    executed = 0
    if pending:
        executed = _execute(
            pending, cfg, log_path, on_done, stop_after, client, scheduler, workers, processes
        )
    rows = [done[i]["row"] for i in sorted(done)]
    paths = {"runs": log_path, "campaign": out / "campaign.json"}
    summary: dict = {}
    if len(rows) == total:
        paths["results"] = write_table(rows, out / "results.csv")
        summary = summarize(cfg, rows, [done[i] for i in sorted(done)])
        (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
        paths["summary"] = out / "summary.json"
        if plots:
            paths.update(_plots(cfg, rows, out))
    return CampaignResult(rows, paths, summary, executed, time.perf_counter() - t_wall)


def _execute(pending, cfg, log_path, on_done, stop_after, client, scheduler, workers, processes):
    """Run the pending runs serially or on Dask; returns how many ran."""
    log = _Log(log_path)
    try:
        if client is None and scheduler is None and workers == 0:
            return _serial(pending, cfg, log, on_done, stop_after)
        if client is not None:
            return _dask(pending, cfg, log, on_done, stop_after, client)
        distributed = import_distributed()
        if scheduler is not None:
            try:
                with distributed.Client(scheduler, timeout="10s") as c:
                    return _dask(pending, cfg, log, on_done, stop_after, c)
            except OSError as exc:
                raise QpmpcError(f"cannot reach the scheduler {scheduler!r}: {exc}") from None
        with _local_cluster(workers, processes) as cluster:
            with distributed.Client(cluster) as c:
                return _dask(pending, cfg, log, on_done, stop_after, c)
    finally:
        log.close()


def _plots(cfg, rows: list[dict], out: Path) -> dict:
    """The heat map and distributions (skipped without matplotlib); ``{name: path}``."""
    try:
        from .sweep_plots import plot_distributions, plot_heatmap
    except QpmpcError:  # pragma: no cover
        return {}
    paths = {}
    try:
        axes = heatmap_axes(cfg)
        if axes is not None:
            paths["heatmap"] = plot_heatmap(rows, axes, out / "heatmap.png", cfg)
        paths["distributions"] = plot_distributions(rows, out / "distributions.png")
    except QpmpcError:
        pass
    return paths


# ---------------------------------------------------------------------------------- outputs
def columns(rows: list[dict]) -> list[str]:
    """Table columns: id, seed, the axes, the metrics, then any plant metrics (sorted)."""
    first = ["run_id", "seed", *AXES, "success", *METRIC_KEYS]
    extra = sorted({k for r in rows for k in r} - set(first) - {"error"})
    return [*first, *extra, "error"]


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def write_table(rows: list[dict], path: Path) -> Path:
    """Write ``rows`` to ``path`` (``results.csv``): one row per run (floats at full precision;
    missing values empty)."""
    cols = columns(rows)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([_cell(r.get(c)) for c in cols])
    return path


def heatmap_axes(cfg: CampaignConfig) -> tuple[str, str] | None:
    """The configured heat-map axes, else the first two varied ones (None if fewer)."""
    if cfg.heatmap:
        return cfg.heatmap
    varied = cfg.varied()
    return (varied[0], varied[1]) if len(varied) >= 2 else None


def _quantiles(x) -> dict:
    a = np.asarray([v for v in x if v is not None and math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"median": None, "p90": None, "max": None}
    return {
        "median": float(np.median(a)),
        "p90": float(np.percentile(a, 90)),
        "max": float(a.max()),
    }


def summarize(cfg: CampaignConfig, rows: list[dict], records: list[dict]) -> dict:
    """Success rates and metric quantiles of ``rows`` overall, per (controller, plant) and per
    value of every axis ``cfg`` varies; run wall times from the log ``records``."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(f"{r['controller']} / {r['plant']}", []).append(r)

    def block(rs):
        return {
            "runs": len(rs),
            "success_rate": float(np.mean([r["success"] for r in rs])) if rs else None,
            "errors": sum(1 for r in rs if r.get("error")),
            "cost": _quantiles([r.get("cost") for r in rs]),
            "final_position_error": _quantiles([r.get("final_position_error") for r in rs]),
            "rms_position_error_settled": _quantiles(
                [r.get("rms_position_error_settled") for r in rs]
            ),
        }

    per_axis = {}
    for ax in cfg.varied():
        vals: dict[str, list] = {}
        for r in rows:
            vals.setdefault(str(r[ax]), []).append(r["success"])
        per_axis[ax] = {k: float(np.mean(v)) for k, v in sorted(vals.items())}
    return {
        "name": cfg.name,
        "digest": cfg.digest(),
        "runs": len(rows),
        "success_bound": cfg.success_bound,
        "max_fallbacks": cfg.max_fallbacks,
        "overall": block(rows),
        "by_controller_plant": {k: block(v) for k, v in sorted(groups.items())},
        "success_rate_by_axis": per_axis,
        "run_wall_s": _quantiles([rec["wall_s"] for rec in records]),
        "terminal_builds": int(sum(rec.get("terminal_builds", 0) for rec in records)),
        "code": code_revision(),
    }


def summary_text(summary: dict) -> str:
    """A few lines for the terminal."""
    lines = [
        f"  campaign {summary['name']}: {summary['runs']} runs, success rate "
        f"{100 * summary['overall']['success_rate']:.0f} %"
    ]
    for k, b in summary["by_controller_plant"].items():
        fe = b["final_position_error"]["median"]
        fe_s = f"{100 * fe:.2f} cm" if fe is not None else "n/a"
        lines.append(
            f"    {k:<32} success {100 * b['success_rate']:5.1f} %  median final "
            f"error {fe_s}  runs {b['runs']}"
        )
    return "\n".join(lines)


__all__ = [
    "SWEEP_INSTALL_HINT",
    "CampaignResult",
    "check_controllers",
    "check_campaign",
    "check_output",
    "check_references",
    "code_revision",
    "columns",
    "heatmap_axes",
    "import_distributed",
    "read_log",
    "run_campaign",
    "summarize",
    "summary_text",
    "write_table",
]
