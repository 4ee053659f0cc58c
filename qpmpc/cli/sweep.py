"""``qpmpc sweep``: a robustness campaign (grid or seeded random sample) on Dask.

Exit code 0 when every run finished (whatever its success), 2 on bad arguments or settings.
"""

from __future__ import annotations

import argparse

from .common import Progress

COMMAND = "sweep"
HELP = (
    "robustness campaign over start, reference, plant, model error, disturbance, noise, "
    "controller and terminal mode, on Dask"
)


def _workers(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--workers must be an integer, got {s!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"--workers must be >= 0, got {v}")
    return v


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``qpmpc sweep``."""
    p = subparsers.add_parser(
        COMMAND,
        help=HELP,
        description="Run every run of a campaign file (TOML or JSON; see docs/sweep.md) as a "
        "Dask task; write results.csv, summary.json and the plots into --out. A campaign that "
        "was interrupted resumes from the runs already in --out.",
    )
    p.add_argument("--config", required=True, metavar="FILE", help="campaign .toml or .json")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--workers",
        type=_workers,
        metavar="N",
        help="LocalCluster workers (default: one per core; 0: serial)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: a "
        "LocalCluster of --workers)",
    )
    p.add_argument("--no-plots", action="store_true", help="write no PNG")
    p.add_argument("--no-progress", action="store_true", help="never show progress on stderr")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Run or resume the campaign; print where the outputs are and a short summary."""
    from ..run.sweep import check_campaign, import_distributed, run_campaign, summary_text
    from ..run.sweep_config import expand_runs, load_config
    from .common import CLIError, output_dir

    if args.workers is not None and args.scheduler is not None:
        raise CLIError("--workers and --scheduler exclude each other")
    output_dir("--out", args.out)
    cfg = load_config(args.config)
    check_campaign(cfg, args.out)  # every file it names, before anything runs
    if args.workers != 0:
        import_distributed()  # fail early with the install hint
    n = len(expand_runs(cfg))
    prog = Progress(f"campaign {cfg.name} ({n} runs)", enabled=not args.no_progress, after=0.0)
    res = run_campaign(
        cfg,
        args.out,
        workers=args.workers,
        scheduler=args.scheduler,
        progress=prog,
        plots=not args.no_plots,
    )
    print(f"  {res.executed} runs executed, {n - res.executed} taken from {args.out}/runs.jsonl")
    print(summary_text(res.summary))
    for key in ("results", "summary", "heatmap", "distributions"):
        if key in res.paths:
            print(f"  wrote {res.paths[key]}")
    return 0


__all__ = ["COMMAND", "HELP", "add_parser", "run"]
