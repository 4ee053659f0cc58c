"""How a campaign is executed and what it writes besides the table: the serial and Dask
executors' ``stop_after``, the LocalCluster they build, the campaign's own ``campaign.json``
and the PNG plots. Campaigns of two 1 s kinematic runs (about 4 s in all)."""

from __future__ import annotations

import json
import os
import time

import pytest

from qpmpc.run.sweep import _local_cluster, read_log, run_campaign
from qpmpc.run.sweep_config import parse_config

distributed = pytest.importorskip("distributed", reason="needs dask.distributed (qpmpc[sweep])")

TINY = {
    "name": "tiny",
    "seed": 1,
    "duration": 1.0,
    "axes": {"reference": ["circle"], "plant": ["kinematic"], "noise": [0.0, 0.01, 0.02]},
}  # 3 runs


def _lines(path) -> int:
    return len(path.read_text().splitlines())


@pytest.mark.parametrize("stop", [0, 1, 2])
def test_a_serial_campaign_stops_after_the_runs_asked_for(tmp_path, stop):
    res = run_campaign(parse_config(TINY), tmp_path, workers=0, stop_after=stop, plots=False)
    assert res.executed == stop == len(res.rows) == _lines(tmp_path / "runs.jsonl")
    assert [r["run_id"] for r in res.rows] == list(range(stop))  # serial: in run order
    assert "results" not in res.paths and res.summary == {}


def test_a_dask_campaign_stops_after_the_runs_asked_for_and_cancels_the_rest(tmp_path):
    cfg = parse_config(TINY)
    with distributed.Client(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as client:
        res = run_campaign(cfg, tmp_path, client=client, stop_after=1, plots=False)
        assert res.executed == 1 == _lines(tmp_path / "runs.jsonl")
        keys = {f"qpmpc-run-{cfg.digest()}-{i}" for i in range(3)}
        # every future of the campaign was submitted under its key and is done or released
        assert not keys & {k for k, s in client.processing().items() if s}
    # resumed serially: on the same client the cancelled keys may not be released yet (a
    # resubmission under a key still being cancelled is itself cancelled)
    rest = run_campaign(cfg, tmp_path, workers=0, plots=False)
    assert rest.executed == 2 and len(read_log(tmp_path / "runs.jsonl", 3)) == 3
    assert [r["run_id"] for r in rest.rows] == [0, 1, 2]


def _http_addresses(cluster) -> set:
    """``(host, port)`` of every socket the scheduler's HTTP server listens on (tornado keeps
    them in ``_sockets``)."""
    return {s.getsockname()[:2] for s in cluster.scheduler.http_server._sockets.values()}


def test_the_local_cluster_has_single_threaded_workers_and_serves_http_on_the_loopback():
    """Two thread workers of one thread each; the scheduler's HTTP server (distributed always
    starts one) on 127.0.0.1 only and not on the fixed 8787 (it was on every interface)."""
    with _local_cluster(2, processes=False) as cluster:
        info = cluster.scheduler_info
        assert len(info["workers"]) == 2
        assert all(w["nthreads"] == 1 for w in info["workers"].values())
        assert cluster.scheduler_address.startswith("inproc://")
        (addr,) = _http_addresses(cluster)
        assert addr[0] == "127.0.0.1" and addr[1] != 8787
    with _local_cluster(None, processes=False) as cluster:
        assert len(cluster.scheduler_info["workers"]) == (os.cpu_count() or 1)


def test_a_cluster_of_worker_processes_listens_on_the_loopback_only():
    with _local_cluster(1, processes=True) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        (worker,) = cluster.scheduler_info["workers"]
        assert worker.startswith("tcp://127.0.0.1:")
        assert {h for h, _ in _http_addresses(cluster)} == {"127.0.0.1"}


def _log_error_in_worker(message: str) -> None:
    import logging

    logging.getLogger("distributed.worker").error(message)


def test_a_campaign_s_workers_are_processes_by_default_and_threads_of_this_one_if_asked(
    tmp_path, fresh_terminal_sets
):
    """Where the runs ran, read from the certified sets they built: a thread worker builds
    into this process's shared cache, a worker process into its own (the store is off)."""
    import qpmpc.terminal.cache as tc

    cfg = parse_config({**TINY, "duration": 0.3, "axes": {**TINY["axes"], "noise": [0.0]}})
    threads = run_campaign(cfg, tmp_path / "t", workers=1, processes=False, plots=False)
    assert tc.shared_builds() == threads.summary["terminal_builds"] >= 1
    tc._SHARED.clear()
    procs = run_campaign(cfg, tmp_path / "p", workers=1, plots=False)  # the documented default
    assert procs.summary["terminal_builds"] >= 1 and tc.shared_builds() == 0


def test_the_workers_error_logs_stay_off_the_terminal(capfd):
    """distributed's own ERROR logs (heartbeats racing the shutdown) printed tracebacks after a
    campaign that succeeded; a worker process's ERROR record now reaches no stream."""
    capfd.readouterr()
    with _local_cluster(1, processes=True) as cluster:
        with distributed.Client(cluster) as client:
            client.run(_log_error_in_worker, "qpmpc-probe-message")
    assert "qpmpc-probe-message" not in "".join(capfd.readouterr())


def test_the_campaign_file_holds_the_digest_and_the_config_and_is_kept(tmp_path):
    cfg = parse_config(TINY)
    run_campaign(cfg, tmp_path, workers=0, stop_after=1, plots=False)
    meta = tmp_path / "campaign.json"
    doc = json.loads(meta.read_text())
    assert doc == {"digest": cfg.digest(), "config": json.loads(json.dumps(cfg.to_dict()))}
    assert meta.read_text() == json.dumps(doc, indent=1)
    stamp = meta.stat().st_mtime_ns
    os.utime(meta, ns=(stamp - 10**9, stamp - 10**9))
    run_campaign(cfg, tmp_path, workers=0, plots=False)  # resumed: the file is not rewritten
    assert meta.stat().st_mtime_ns == stamp - 10**9


def test_a_stopped_and_resumed_campaign_reports_progress_paths_summary_and_wall_time(tmp_path):
    cfg = parse_config(TINY)
    calls: list[tuple[int, int]] = []
    t0 = time.perf_counter()
    part = run_campaign(cfg, tmp_path, workers=0, stop_after=2, plots=False,
                        progress=lambda done, total: calls.append((done, total)))  # fmt: skip
    elapsed = time.perf_counter() - t0
    assert calls == [(1, 3), (2, 3)]
    assert 0.0 < part.wall_s <= elapsed
    assert part.paths == {"runs": tmp_path / "runs.jsonl", "campaign": tmp_path / "campaign.json"}
    calls.clear()
    full = run_campaign(cfg, tmp_path, workers=0, plots=False,
                        progress=lambda done, total: calls.append((done, total)))  # fmt: skip
    assert calls == [(3, 3)]  # counted on from the two runs already in the log
    assert full.executed == 1
    assert full.paths == {
        "runs": tmp_path / "runs.jsonl",
        "campaign": tmp_path / "campaign.json",
        "results": tmp_path / "results.csv",
        "summary": tmp_path / "summary.json",
    }
    # the rows in run order, the log's own (two read back, one just run)
    log = read_log(tmp_path / "runs.jsonl", 3)
    assert json.loads(json.dumps([log[i]["row"] for i in range(3)])) == json.loads(
        json.dumps(full.rows)
    )
    text = (tmp_path / "summary.json").read_text()
    assert text.startswith('{\n "')  # indent 1
    assert json.loads(text) == json.loads(json.dumps(full.summary, default=str))
    assert full.summary["runs"] == 3
    rate = sum(bool(log[i]["row"]["success"]) for i in range(3)) / 3
    assert full.summary["overall"]["success_rate"] == pytest.approx(rate)


def _png(path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 1000


def test_the_plots_are_written_and_named_in_the_paths(tmp_path):
    pytest.importorskip("matplotlib")
    two = {**TINY, "axes": {**TINY["axes"], "model_error": [0.8, 1.2]}, "duration": 0.5}
    res = run_campaign(parse_config({**two, "axes": {**two["axes"], "noise": [0.0, 0.01]}}),
                       tmp_path / "two", workers=0)  # fmt: skip
    assert res.paths["heatmap"] == tmp_path / "two" / "heatmap.png"
    assert res.paths["distributions"] == tmp_path / "two" / "distributions.png"
    assert _png(res.paths["heatmap"]) and _png(res.paths["distributions"])
    one = run_campaign(parse_config(TINY), tmp_path / "one", workers=0)  # one varied axis
    assert "heatmap" not in one.paths and not (tmp_path / "one" / "heatmap.png").exists()
    assert _png(one.paths["distributions"])
    off = run_campaign(parse_config(TINY), tmp_path / "off", workers=0, plots=False)
    assert not {"heatmap", "distributions"} & set(off.paths)
    assert not (tmp_path / "off" / "distributions.png").exists()


def test_a_given_client_runs_the_campaign_on_its_cluster_under_the_campaign_s_keys(tmp_path):
    """With ``client=`` (even with ``workers=0``) every run is a task of that cluster, keyed
    ``qpmpc-run-<digest>-<run id>``; each row's success is the rule of its metrics (final
    error below the bound, fallbacks within the limit) with the campaign's settings."""
    # the three 1 s runs end 0.382, 0.384 and 0.387 m off: a bound between the last two
    cfg = parse_config({**TINY, "success_bound": 0.3855, "max_fallbacks": 0})
    keys = []
    with distributed.Client(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as client:
        client.cluster.scheduler.add_plugin(_KeyLog(keys))
        res = run_campaign(cfg, tmp_path, client=client, workers=0, plots=False)
    assert res.executed == 3
    assert sorted(keys) == sorted(f"qpmpc-run-{cfg.digest()}-{i}" for i in range(3))
    for r in res.rows:
        want = r["final_position_error"] < 0.3855 and r["fallbacks"] <= 0
        assert r["success"] is want
    assert {r["success"] for r in res.rows} == {True, False}  # the bound separates the runs


class _KeyLog(distributed.diagnostics.plugin.SchedulerPlugin):
    """Records the key of every task the scheduler is given."""

    def __init__(self, keys: list) -> None:
        self.keys = keys

    def update_graph(self, scheduler, *, keys, **kw) -> None:
        self.keys.extend(str(k) for k in keys)


def test_a_campaign_on_a_scheduler_address_runs_there(tmp_path):
    cfg = parse_config(TINY)
    keys: list = []
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address="127.0.0.1:0"
    ) as cluster:
        cluster.scheduler.add_plugin(_KeyLog(keys))
        res = run_campaign(cfg, tmp_path, scheduler=cluster.scheduler_address, plots=False)
    assert res.executed == 3 and len(keys) == 3


def test_the_summary_text_gives_the_rates_in_percent():
    from qpmpc.run.sweep import summary_text

    block = {"success_rate": 0.6, "runs": 5, "final_position_error": {"median": 0.0123}}
    s = {"name": "x", "runs": 5, "overall": block, "by_controller_plant": {"mpc / k": block}}
    assert summary_text(s).split("\n") == [
        "  campaign x: 5 runs, success rate 60 %",
        f"    {'mpc / k':<32} success  60.0 %  median final error 1.23 cm  runs 5",
    ]
