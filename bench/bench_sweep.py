"""Campaign throughput: the same campaign serially in one process and on a loopback Dask
``LocalCluster`` (worker processes, one thread each), and a check that the tables agree.

The campaign: ``circle`` and ``figure8`` for 15 s on the kinematic and the dynamic plant (1 kHz
inner loop), model error 0.7 / 1.0 / 1.3, no noise and 1 cm noise: 24 runs. Usage::

    python bench/bench_sweep.py [--workers 2] [--json bench/results/sweep.json]

Cluster start-up is included in the cluster's wall time (and reported apart). Wall times
depend on the machine and its load; they are measurements, never assertions.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from qpmpc.run.sweep import import_distributed, run_campaign
from qpmpc.run.sweep_config import parse_config

CAMPAIGN = {
    "name": "bench",
    "seed": 0,
    "duration": 15.0,
    "axes": {
        "reference": ["circle", "figure8"],
        "plant": ["kinematic", "dynamic"],
        "model_error": [0.7, 1.0, 1.3],
        "noise": [0.0, 0.01],
    },
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--json", metavar="OUT.json")
    args = ap.parse_args(argv)
    cfg = parse_config(CAMPAIGN)
    distributed = import_distributed()
    out: dict = {
        "runs": None,
        "workers": args.workers,
        "cpus": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
    }
    with tempfile.TemporaryDirectory() as d:
        serial = run_campaign(cfg, Path(d) / "serial", workers=0, plots=False)
        out["runs"] = len(serial.rows)
        out["serial_s"] = serial.wall_s
        t0 = time.perf_counter()
        with (
            distributed.LocalCluster(
                n_workers=args.workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                silence_logs=40,
            ) as cluster,
            distributed.Client(cluster) as client,
        ):
            out["cluster_start_s"] = time.perf_counter() - t0
            par = run_campaign(cfg, Path(d) / "dask", client=client, plots=False)
        out["cluster_s"] = time.perf_counter() - t0
        out["cluster_runs_s"] = par.wall_s
        same = (Path(d) / "serial" / "results.csv").read_text() == (
            Path(d) / "dask" / "results.csv"
        ).read_text()
        out["tables_identical"] = same
    n = out["runs"]
    out["serial_runs_per_s"] = n / out["serial_s"]
    out["cluster_runs_per_s"] = n / out["cluster_runs_s"]
    print(
        f"{n} runs: serial {out['serial_s']:.1f} s ({out['serial_runs_per_s']:.2f} runs/s); "
        f"LocalCluster {args.workers} workers {out['cluster_runs_s']:.1f} s "
        f"({out['cluster_runs_per_s']:.2f} runs/s) + start-up {out['cluster_start_s']:.1f} s; "
        f"tables identical: {same}"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
