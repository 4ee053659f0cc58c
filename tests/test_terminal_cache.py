"""The on-disk store of certified cells and the provider's report/failure interface.

Every test uses a ``tmp_path`` cache directory (never ``~/.cache``). A warm start must give the
very sets of the cold one; corrupt, truncated, foreign-key and other-version files are rebuilt
and counted; an unwritable directory degrades to memory.
"""

import dataclasses
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from qpmpc import ConstantTwist, MPCConfig, TrackingMPC
from qpmpc.cli.main import main
from qpmpc.terminal.cache import CertifiedSetCache
from qpmpc.terminal.cell import CertifiedSet, SetParams, TwistCell
from qpmpc.terminal.providers import CertifiedTerminalProvider
from qpmpc.terminal.store import TerminalSetStore, default_cache_root

DT, VMAX, WMAX = 0.1, 0.5, 1.0
Q = np.diag([0.5, 0.5, 0.5])
P = np.diag([0.2, 0.2])
TWISTS = ((0.3, 0.3), (0.32, 0.3))  # two neighbouring cells (the second warm-started)
# A cheap construction (smaller sets, fewer samples): the store does not depend on the tuning.
FAST = SetParams(
    search_interior=60,
    search_boundary=60,
    search_evals=8,
    polish_evals=0,
    final_interior=300,
    final_boundary=200,
)


def _cache(store):
    return CertifiedSetCache(DT, Q, P, VMAX, WMAX, params=FAST, store=store)


def _same(a: CertifiedSet, b: CertifiedSet) -> None:
    for f in dataclasses.fields(CertifiedSet):
        if f.name == "build_time_s":
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert x == y, f.name


@pytest.fixture(scope="module")
def cold(tmp_path_factory):
    """A store filled by a cold start: ``(root, {twist: set})``."""
    root = tmp_path_factory.mktemp("store")
    cache = _cache(TerminalSetStore(root))
    sets = {tw: cache.lookup(*tw) for tw in TWISTS}
    assert cache.stats.builds == 2 and cache.stats.disk_saved == 2 and cache.stats.disk_loaded == 0
    return root, sets


def _copy(root: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(root, dst)
    return dst


def _file(root: Path, twist) -> Path:
    store = TerminalSetStore(root)
    c = _cache(store)
    key = c._key(*twist, 0)
    return store.path(c._config, key)


def _status(root: Path, twist) -> tuple[str, object]:
    """What the store says of the file of ``twist``'s level-0 cell (``store.load``)."""
    store = TerminalSetStore(root)
    c = _cache(store)
    key = c._key(*twist, 0)
    return store.load(c._config, key, c.cell(key), FAST.max_rows)


def test_warm_start_loads_identical_sets_without_building(cold):
    root, sets = cold
    cache = _cache(TerminalSetStore(root))
    for tw in TWISTS:
        cs = cache.lookup(*tw)
        _same(cs, sets[tw])
        assert cs.build_time_s == 0.0
    assert cache.stats.builds == 0 and cache.stats.disk_loaded == 2
    assert cache.stats.disk_rejected == {} and cache.stats.levels == {0: 2}


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty"])
def test_a_corrupt_file_is_rebuilt(cold, tmp_path, damage):
    root, sets = cold
    root = _copy(root, tmp_path)
    f = _file(root, TWISTS[0])
    data = f.read_bytes()
    f.write_bytes(
        {"truncate": data[: len(data) // 2], "garbage": b"\x00junk" * 50, "empty": b""}[damage]
    )
    cache = _cache(TerminalSetStore(root))
    _same(cache.lookup(*TWISTS[0]), sets[TWISTS[0]])
    assert cache.stats.disk_rejected == {"corrupt": 1} and cache.stats.builds == 1
    assert cache.stats.disk_saved == 1  # replaced by a good file
    again = _cache(TerminalSetStore(root))
    again.lookup(*TWISTS[0])
    assert again.stats.disk_loaded == 1 and again.stats.builds == 0


def test_a_file_with_another_key_is_rebuilt(cold, tmp_path):
    root, sets = cold
    root = _copy(root, tmp_path)
    shutil.copy(_file(root, TWISTS[1]), _file(root, TWISTS[0]))  # the neighbour's cell
    cache = _cache(TerminalSetStore(root))
    _same(cache.lookup(*TWISTS[0]), sets[TWISTS[0]])
    assert cache.stats.disk_rejected == {"key": 1} and cache.stats.builds == 1


def test_a_file_from_another_version_is_rebuilt(cold, tmp_path):
    root, sets = cold
    old = _cache(TerminalSetStore(tmp_path, version="0.0.0-old"))
    old.lookup(*TWISTS[0])
    assert old.stats.disk_saved == 1
    cache = _cache(TerminalSetStore(tmp_path))
    _same(cache.lookup(*TWISTS[0]), sets[TWISTS[0]])
    assert cache.stats.disk_rejected == {"version": 1} and cache.stats.builds == 1


def test_a_file_with_bad_numbers_is_rebuilt(cold, tmp_path):
    """Right key, wrong content: non-finite rows, wrong shapes, another cell's bounds."""
    root, sets = cold
    root = _copy(root, tmp_path)
    f = _file(root, TWISTS[0])
    with np.load(f) as z:
        good = {k: z[k] for k in z.files}
    bad_H = dict(good, H=np.full_like(good["H"], np.nan))
    bad_K = dict(good, K=good["K"][:1])
    bad_cell = dict(good, cell=good["cell"] * 1.01)
    for bad in (bad_H, bad_K, bad_cell):
        np.savez(f, **bad)
        cache = _cache(TerminalSetStore(root))
        _same(cache.lookup(*TWISTS[0]), sets[TWISTS[0]])
        assert cache.stats.disk_rejected == {"invalid": 1}


def test_unwritable_cache_dir_degrades_to_memory(tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the cache directory should be")
    cache = _cache(TerminalSetStore(blocker / "qpmpc"))
    cs = cache.lookup(*TWISTS[0])
    assert isinstance(cs, CertifiedSet)
    assert cache.stats.disk_errors == 1 and cache.stats.disk_saved == 0
    assert cache.lookup(*TWISTS[0]) is cs  # kept in memory
    cache.lookup(*TWISTS[1])
    assert cache.stats.disk_errors == 2


def test_default_location_and_switch(monkeypatch, tmp_path):
    monkeypatch.setenv("QPMPC_CACHE_DIR", str(tmp_path / "explicit"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("QPMPC_TERMINAL_CACHE", raising=False)
    assert default_cache_root() == tmp_path / "explicit"
    monkeypatch.delenv("QPMPC_CACHE_DIR")
    assert default_cache_root() == tmp_path / "xdg" / "qpmpc"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_cache_root() == tmp_path / "home" / ".cache" / "qpmpc"
    assert TerminalSetStore.from_env().root == tmp_path / "home" / ".cache" / "qpmpc"
    for off in ("off", "OFF", "0"):
        monkeypatch.setenv("QPMPC_TERMINAL_CACHE", off)
        assert TerminalSetStore.from_env() is None


def test_provider_uses_the_environment_store(monkeypatch, tmp_path):
    monkeypatch.setenv("QPMPC_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("QPMPC_TERMINAL_CACHE", raising=False)
    prov = CertifiedTerminalProvider(MPCConfig())
    assert prov.cache.store.root == tmp_path
    prov.ingredients(*TWISTS[0])
    assert prov.cells == 1 and len(list(tmp_path.rglob("*.npz"))) == 1
    monkeypatch.setenv("QPMPC_TERMINAL_CACHE", "off")
    assert CertifiedTerminalProvider(MPCConfig()).cache.store is None


def test_simulate_no_terminal_cache_writes_nothing(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("QPMPC_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("QPMPC_TERMINAL_CACHE", raising=False)
    argv = [
        "simulate",
        "--scenario",
        "circle",
        "--duration",
        "0.5",
        "--no-progress",
        "--no-terminal-cache",
        "--dt",
        "0.09",
    ]
    assert main(argv) == 0
    assert list(tmp_path.rglob("*.npz")) == []
    assert main(argv[:-3] + ["--dt", "0.09"]) == 0  # the default writes its cells
    assert len(list(tmp_path.rglob("*.npz"))) >= 1
    capsys.readouterr()


def test_solve_failed_drops_the_rows_and_cells_are_counted(monkeypatch, tmp_path):
    monkeypatch.setenv("QPMPC_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("QPMPC_TERMINAL_CACHE", raising=False)
    prov = CertifiedTerminalProvider(MPCConfig())
    cs = prov.ingredients(0.3, 0.3).source
    assert prov.cells == 1 and prov.cell_stats.lookups >= 1
    inside = 0.3 * cs.vertices[0]
    assert prov.ingredients(0.3, 0.3, inside).imposed
    prov.solve_failed()
    assert not prov.ingredients(0.3, 0.3, 0.31 * cs.vertices[0]).imposed  # new, valid hint
    assert prov.failed_solves == 1
    assert prov.ingredients(0.3, 0.3, 0.32 * cs.vertices[0]).imposed  # re-activated
    assert prov.activations == 2
    prov.reset()
    assert prov.failed_solves == 0 and prov.activations == 0


def test_controller_second_start_builds_nothing(monkeypatch, tmp_path):
    """Two constructions of the same configuration in fresh caches (as two processes): the
    second loads every cell from disk."""
    import qpmpc.terminal.cache as tc

    monkeypatch.setenv("QPMPC_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("QPMPC_TERMINAL_CACHE", raising=False)
    ref = ConstantTwist(0.25, 0.1)
    cfg = MPCConfig(dt=0.07)
    monkeypatch.setattr(tc, "_SHARED", {})
    first = TrackingMPC(cfg, ref).terminal
    monkeypatch.setattr(tc, "_SHARED", {})
    second = TrackingMPC(cfg, ref).terminal
    assert first.cell_stats.builds >= 1 and second.cell_stats.builds == 0
    assert second.cell_stats.disk_loaded == first.cell_stats.builds
    assert second.cells == first.cells


# ---------------------------------------------------------------------------------- keys
def _variants():
    """``(field, kwargs)`` of configurations that differ from the base in one field each: the
    sample time, every entry class of the weights, the bounds and every ``SetParams`` field."""
    base = {"dt": DT, "Q": Q, "P": P, "v_max": VMAX, "w_max": WMAX, "params": FAST}
    Q2, P2, Qo = Q.copy(), P.copy(), Q.copy()
    Q2[2, 2] = 0.6
    P2[1, 1] = 0.3
    Qo[0, 1] = Qo[1, 0] = 0.01  # an off-diagonal entry
    yield "dt", {**base, "dt": 0.05}
    yield "Q", {**base, "Q": Q2}
    yield "Q off-diagonal", {**base, "Q": Qo}
    yield "P", {**base, "P": P2}
    yield "v_max", {**base, "v_max": 0.6}
    yield "w_max", {**base, "w_max": 1.2}
    for f in dataclasses.fields(SetParams):
        old = getattr(FAST, f.name)
        if isinstance(old, str):
            new = "always" if old != "always" else "never"
        else:
            new = old + 1 if isinstance(old, int) else old * 1.5
        yield f.name, {**base, "params": dataclasses.replace(FAST, **{f.name: new})}


def test_the_store_key_covers_every_field_that_changes_a_set(tmp_path):
    """A set certified for one configuration must never be read for another: every field of the
    configuration (dt first) changes the key and the directory; equal values give the same key
    whatever their types."""
    store = TerminalSetStore(tmp_path)
    key = TerminalSetStore.config_key(DT, Q, P, VMAX, WMAX, FAST)
    same = TerminalSetStore.config_key(
        0.1, np.diag([0.5, 0.5, 0.5]).tolist(), [[0.2, 0], [0, 0.2]], 0.5, 1, FAST
    )
    assert same == key
    seen = {store.path(key, (0, 1, 2)).parent}
    for name, kw in _variants():
        other = TerminalSetStore.config_key(**kw)
        assert other != key, name
        seen.add(store.path(other, (0, 1, 2)).parent)
    assert len(seen) == 1 + len(list(_variants()))  # every configuration in its own directory


def test_a_set_stored_at_one_dt_is_not_loaded_at_another(cold, tmp_path):
    root, _ = cold
    root = _copy(root, tmp_path)
    other = CertifiedSetCache(0.05, Q, P, VMAX, WMAX, params=FAST, store=TerminalSetStore(root))
    cs = other.lookup(*TWISTS[0])
    assert other.stats.disk_loaded == 0 and other.stats.builds >= 1
    assert other.stats.disk_rejected == {}  # not even found: another directory
    same = _cache(TerminalSetStore(root))  # the stored dt still loads
    same.lookup(*TWISTS[0])
    assert same.stats.disk_loaded == 1 and same.stats.builds == 0
    assert cs is not None and cs.tau == max(0.05, FAST.tau_min)


def test_the_shared_cache_is_shared_only_by_identical_configurations(monkeypatch, tmp_path):
    """The process-wide cache of one configuration is never handed to another (a set
    certified at dt 0.1 is not certified at dt 0.05): each returned cache holds exactly the
    configuration asked for; the same configuration (any array types) gets the same object."""
    import qpmpc.terminal.cache as tc

    monkeypatch.setattr(tc, "_SHARED", {})
    base = {"dt": DT, "Q": Q, "P": P, "v_max": VMAX, "w_max": WMAX, "params": FAST}
    first = tc.shared_cache(**base)
    again = tc.shared_cache(0.1, Q.tolist(), P.tolist(), 0.5, 1, FAST)
    assert again is first
    caches = {id(first)}
    for name, kw in _variants():
        c = tc.shared_cache(**kw)
        assert c is not first, name
        assert c._config == TerminalSetStore.config_key(**kw), name
        assert (c.dt, c.v_max, c.w_max, c.params) == (
            kw["dt"],
            kw["v_max"],
            kw["w_max"],
            kw["params"],
        ), name
        np.testing.assert_array_equal(c.Q, kw["Q"], err_msg=name)
        np.testing.assert_array_equal(c.P, kw["P"], err_msg=name)
        caches.add(id(c))
    # another store (or none) is another cache too: the counters of a run name their store
    a, b = TerminalSetStore(tmp_path / "a"), TerminalSetStore(tmp_path / "b")
    with_a = tc.shared_cache(**base, store=a)
    assert with_a is not first and with_a.store is a
    assert tc.shared_cache(**base, store=TerminalSetStore(tmp_path / "a")) is with_a
    assert tc.shared_cache(**base, store=b) is not with_a
    assert tc.shared_cache(**base, store=TerminalSetStore(tmp_path / "a", "0.0-old")) is not with_a
    assert len(caches) == 1 + len(list(_variants()))


# ---------------------------------------------------------------------------------- the file
def test_file_layout_and_keys_are_the_documented_ones(tmp_path):
    """``root/terminal-sets/<sha256(config)[:24]>/L<l>_I<i>_J<j>.npz``; the stored key is the
    canonical JSON of the configuration, the cell, the package and the format versions."""
    import hashlib
    import json

    from qpmpc.core.version import __version__
    from qpmpc.terminal.store import FORMAT_VERSION

    store = TerminalSetStore(tmp_path)
    assert store.version == __version__ and repr(store) == f"TerminalSetStore({str(tmp_path)!r})"
    config = TerminalSetStore.config_key(DT, Q, P, VMAX, WMAX, FAST)
    doc = json.loads(config)
    assert doc["dt"] == "0.1" and doc["v_max"] == "0.5" and doc["w_max"] == "1.0"
    assert doc["Q"] == [repr(float(x)) for x in Q.ravel()] and len(doc["P"]) == 4
    assert doc["params"] == {k: repr(v) for k, v in dataclasses.asdict(FAST).items()}
    assert config == json.dumps(doc, sort_keys=True, separators=(",", ":"))
    digest = hashlib.sha256(config.encode()).hexdigest()[:24]
    assert store.path(config, (2, -3, 4)) == tmp_path / "terminal-sets" / digest / "L2_I-3_J4.npz"
    key = json.loads(store.file_key(config, (2, -3, 4)))
    assert key == {
        "config": config,
        "cell": [2, -3, 4],
        "version": __version__,
        "format": FORMAT_VERSION,
    }
    assert TerminalSetStore(tmp_path, version="9.9").file_key(config, (0, 0, 0)) != store.file_key(
        config, (0, 0, 0)
    )


def test_subdivided_and_uncertified_entries_round_trip(tmp_path):
    from qpmpc.terminal.store import SUBDIVIDED

    store = TerminalSetStore(tmp_path)
    config = TerminalSetStore.config_key(DT, Q, P, VMAX, WMAX, FAST)
    cell = TwistCell(0.3, 0.33, 0.2, 0.26)
    assert store.load(config, (0, 1, 1), cell, 64) == ("missing", None)
    assert store.save(config, (0, 1, 1), SUBDIVIDED) and store.save(config, (4, 1, 1), None)
    assert store.load(config, (0, 1, 1), cell, 64) == ("hit", SUBDIVIDED)
    assert store.load(config, (4, 1, 1), cell, 64) == ("hit", None)
    path = store.path(config, (0, 1, 1))
    with np.load(path) as z:
        assert str(z["kind"]) == "subdivided" and set(z.files) == {"key", "kind"}
    np.savez(path, key=np.load(path)["key"], kind=np.array("pyramid"))
    assert store.load(config, (0, 1, 1), cell, 64) == ("rejected:invalid", None)
    assert list(path.parent.glob("*.tmp")) == []


def test_a_failed_write_leaves_no_temporary_file(tmp_path):
    store = TerminalSetStore(tmp_path)
    config = TerminalSetStore.config_key(DT, Q, P, VMAX, WMAX, FAST)
    target = store.path(config, (0, 0, 0))
    target.mkdir(parents=True)  # os.replace onto a directory fails
    assert store.save(config, (0, 0, 0), None) is False
    assert [p.name for p in target.parent.iterdir()] == [target.name]


def test_keys_that_cannot_be_read_or_come_from_another_format(cold, tmp_path, monkeypatch):
    import qpmpc.terminal.store as ts

    root, _ = cold
    root = _copy(root, tmp_path)
    f = _file(root, TWISTS[0])
    with np.load(f) as z:
        good = {k: z[k] for k in z.files}
    np.savez(f, **dict(good, key=np.array("{not json")))
    cache = _cache(TerminalSetStore(root))
    cache.lookup(*TWISTS[0])
    assert cache.stats.disk_rejected == {"corrupt": 1}
    monkeypatch.setattr(ts, "FORMAT_VERSION", ts.FORMAT_VERSION + 1)  # files of the old format
    cache = _cache(TerminalSetStore(root))
    cache.lookup(*TWISTS[1])
    assert cache.stats.disk_rejected == {"version": 1}


@pytest.mark.parametrize(
    "damage",
    [
        "h not positive",
        "rows not unit",
        "vertex outside",
        "too many rows",
        "too few rows",
        "vertices 2-D of 2",
        "too few vertices",
        "scalars",
        "missing field",
        "text field",
        "box",
    ],
)
def test_every_validation_of_a_stored_set_rejects_its_damage(cold, tmp_path, damage):
    root, sets = cold
    root = _copy(root, tmp_path)
    f = _file(root, TWISTS[0])
    with np.load(f) as z:
        good = {k: z[k] for k in z.files}
    bad = dict(good)
    H, h, V = good["H"], good["h"], good["vertices"]
    if damage == "h not positive":
        bad["h"] = np.where(np.arange(len(h)) == 0, 0.0, h)
    elif damage == "rows not unit":
        bad["H"], bad["h"] = H * (1 + 1e-6), h * (1 + 1e-6)  # same set, rows not normalized
    elif damage == "vertex outside":
        bad["vertices"] = np.vstack([V, 1.01 * V[:1] / np.max(H @ V[0] / h)])
    elif damage == "too many rows":
        reps = FAST.max_rows // len(h) + 1
        bad["H"], bad["h"] = np.vstack([H] * reps), np.concatenate([h] * reps)
    elif damage == "too few rows":
        bad["H"], bad["h"] = H[:3], h[:3]
    elif damage == "vertices 2-D of 2":
        bad["vertices"] = V[:, :2]
    elif damage == "too few vertices":
        bad["vertices"] = V[:3]
    elif damage == "scalars":
        bad["scalars"] = good["scalars"][:-1]
    elif damage == "missing field":
        del bad["P_f"]
    elif damage == "text field":
        bad["K"] = np.array(["a", "b"])
    elif damage == "box":
        bad["box"] = good["box"][:2]
    np.savez(f, **bad)
    assert _status(root, TWISTS[0]) == ("rejected:invalid", None)  # (read alone: no rebuild)
    np.savez(f, **good)
    status, cs = _status(root, TWISTS[0])
    assert status == "hit"
    _same(cs, sets[TWISTS[0]])


def test_every_spelling_of_off(monkeypatch, tmp_path):
    monkeypatch.setenv("QPMPC_CACHE_DIR", str(tmp_path))
    for off in ("off", "0", "false", "no", "none", "disabled", " Off ", "FALSE"):
        monkeypatch.setenv("QPMPC_TERMINAL_CACHE", off)
        assert TerminalSetStore.from_env() is None, off
    for on in ("on", "1", "yes", ""):
        monkeypatch.setenv("QPMPC_TERMINAL_CACHE", on)
        assert TerminalSetStore.from_env().root == tmp_path, on


# ---------------------------------------------------------------------------------- the cache
def test_cells_tile_the_twist_plane_level_by_level():
    """The cell of a twist contains it; each level halves its parent in ``ln v`` and in ``w``;
    level-0 cells are ``[e^(i D), e^((i+1) D)] x [j dw, (j+1) dw]``, ``dw = w_step_rel v_lo``."""
    c = _cache(None)
    D, rel = FAST.v_log_step, FAST.w_step_rel
    rng = np.random.default_rng(5)
    for v, w in zip(rng.uniform(0.01, 0.49, 60), rng.uniform(-0.99, 0.99, 60), strict=True):
        parent = None
        for level in range(FAST.max_level + 1):
            key = c._key(v, w, level)
            cell = c.cell(key)
            assert cell.contains(v, w), (v, w, level)
            assert np.log(cell.v_hi / cell.v_lo) == pytest.approx(D / 2**level, rel=1e-9)
            if level == 0:
                i, j = key[1], key[2]
                assert (cell.v_lo, cell.v_hi) == pytest.approx((np.exp(i * D), np.exp((i + 1) * D)))
                dw = rel * np.exp(i * D)
                assert (cell.w_lo, cell.w_hi) == pytest.approx((j * dw, (j + 1) * dw))
            else:
                assert cell.w_hi - cell.w_lo == pytest.approx(0.5 * (parent.w_hi - parent.w_lo))
                assert parent.v_lo - 1e-12 <= cell.v_lo and cell.v_hi <= parent.v_hi + 1e-12
                assert parent.w_lo - 1e-12 <= cell.w_lo and cell.w_hi <= parent.w_hi + 1e-12
            parent = cell


def test_no_set_outside_the_speeds_and_turns_the_cache_covers():
    c = _cache(None)
    for v, w in (
        (0.5 * FAST.v_min, 0.0),
        (VMAX, 0.0),
        (0.6, 0.0),
        (0.3, WMAX),
        (0.3, -WMAX),
        (0.3, 1.5),
    ):
        assert c.lookup(v, w) is None, (v, w)
    assert c.stats.lookups == 6 and c.stats.builds == 0 and c.cells() == {}


class _Failing:
    """``build_certified_set`` that fails (returns None) below level ``certify_from`` (by the
    cell's width) and builds for real otherwise; records every call's ``box0`` and duration [s]."""

    def __init__(self, real, certify_from: int) -> None:
        self.real, self.certify_from, self.calls = real, certify_from, []
        self.seconds: list[float] = []

    def __call__(self, cell, *args, box0=None):
        level = round(np.log2(FAST.v_log_step / np.log(cell.v_hi / cell.v_lo)))
        self.calls.append((level, None if box0 is None else np.array(box0)))
        if level < self.certify_from:
            return None
        t0 = time.perf_counter()
        out = self.real(cell, *args, box0=box0)
        self.seconds.append(time.perf_counter() - t0)
        return out


def test_a_cell_that_fails_is_split_and_the_halves_are_stored(monkeypatch, tmp_path):
    import qpmpc.terminal.cache as tc
    from qpmpc.terminal.store import SUBDIVIDED

    fake = _Failing(tc.build_certified_set, certify_from=2)
    monkeypatch.setattr(tc, "build_certified_set", fake)
    store = TerminalSetStore(tmp_path)
    c = _cache(store)
    cs = c.lookup(*TWISTS[0])
    assert isinstance(cs, CertifiedSet) and cs.cell.contains(*TWISTS[0])
    assert [lv for lv, _ in fake.calls] == [0, 1, 2]
    assert c.stats.builds == 3 and c.stats.levels == {0: 1, 1: 1, 2: 1}
    assert c.stats.uncertified == 0 and c.stats.disk_saved == 3
    assert c.cells() == {c._key(*TWISTS[0], 2): cs} and c.certified_sets() == [cs]
    assert c.lookup(*TWISTS[0]) is cs and c.stats.builds == 3  # memory
    k0 = c._key(*TWISTS[0], 0)
    assert store.load(c._config, k0, c.cell(k0), FAST.max_rows) == ("hit", SUBDIVIDED)
    again = _cache(TerminalSetStore(tmp_path))  # another process: all three from disk
    _same(again.lookup(*TWISTS[0]), cs)
    assert again.stats.builds == 0 and again.stats.disk_loaded == 3
    assert again.stats.levels == {0: 1, 1: 1, 2: 1}


def test_a_cell_that_fails_at_every_level_is_uncertified(monkeypatch):
    import qpmpc.terminal.cache as tc

    fake = _Failing(tc.build_certified_set, certify_from=FAST.max_level + 1)
    monkeypatch.setattr(tc, "build_certified_set", fake)
    c = _cache(None)
    assert c.lookup(*TWISTS[0]) is None
    assert [lv for lv, _ in fake.calls] == list(range(FAST.max_level + 1))
    assert c.stats.uncertified == 1 and c.stats.builds == FAST.max_level + 1
    assert c.lookup(*TWISTS[0]) is None and c.stats.builds == FAST.max_level + 1  # remembered
    assert c.certified_sets() == []


def test_a_cell_starts_from_the_nearest_certified_neighbour_box(monkeypatch):
    import qpmpc.terminal.cache as tc

    fake = _Failing(tc.build_certified_set, certify_from=0)
    monkeypatch.setattr(tc, "build_certified_set", fake)
    c = _cache(None)
    (l0, i0, j0) = c._key(0.3, 0.3, 0)
    t_wall = time.perf_counter()
    first = c.lookup(*c.cell((0, i0, j0)).center)
    # the cache's own tuning reaches the construction: the set a direct call builds
    _same(first, fake.real(c.cell((0, i0, j0)), DT, Q, P, VMAX, WMAX, FAST))
    far = c.lookup(*c.cell((0, i0 + 2, j0 + 2)).center)  # two cells away on both axes
    assert fake.calls[0][1] is None
    np.testing.assert_array_equal(fake.calls[1][1], first.box)  # within the 5 x 5 neighbourhood
    near = c.lookup(*c.cell((0, i0 + 3, j0 + 2)).center)  # next to `far` only
    np.testing.assert_array_equal(fake.calls[2][1], far.box)
    c.lookup(*c.cell((0, i0 + 1, j0 + 1)).center)  # first and far at the same distance: first
    np.testing.assert_array_equal(fake.calls[3][1], first.box)
    c.lookup(*c.cell((0, i0 - 6, j0)).center)  # nothing within two cells
    assert fake.calls[4][1] is None
    assert near is not None and c.stats.builds == 5 and c.stats.levels == {0: 5}
    elapsed = time.perf_counter() - t_wall
    assert elapsed >= c.stats.build_time_s >= c.stats.max_build_time_s > 0
    # the stats add up every build (each timed around the call the fake times inside)
    assert len(fake.seconds) == 5 and c.stats.build_time_s >= sum(fake.seconds)
    assert c.stats.max_build_time_s >= max(fake.seconds)


def test_missing_fields_and_pickled_arrays_are_never_trusted(cold, tmp_path):
    """A file without its key is corrupt, one without its kind invalid, and an object array (a
    pickle) is never unpickled: the file is corrupt even when its values are right."""
    root, _ = cold
    root = _copy(root, tmp_path)
    f = _file(root, TWISTS[0])
    with np.load(f) as z:
        good = {k: z[k] for k in z.files}
    for damage, reason in (("key", "corrupt"), ("kind", "invalid")):
        np.savez(f, **{k: v for k, v in good.items() if k != damage})
        assert _status(root, TWISTS[0]) == (f"rejected:{reason}", None), damage
    obj = np.empty(len(good["vertices"]), dtype=object)
    obj[:] = list(good["vertices"])
    np.savez(f, **dict(good, vertices=obj))
    assert _status(root, TWISTS[0]) == ("rejected:corrupt", None)


def test_the_stored_key_is_canonical_json(tmp_path):
    """Files are shared by processes and builds: the key inside is the canonical JSON (sorted
    keys, no spaces), byte for byte."""
    import json

    store = TerminalSetStore(tmp_path)
    config = TerminalSetStore.config_key(DT, Q, P, VMAX, WMAX, FAST)
    key = store.file_key(config, (1, 2, 3))
    assert key == json.dumps(json.loads(key), sort_keys=True, separators=(",", ":"))
    assert ", " not in key and ": " not in key


def test_writes_are_moved_into_place_from_the_same_directory(tmp_path, monkeypatch):
    import qpmpc.terminal.store as ts

    moves = []
    real = ts.os.replace
    monkeypatch.setattr(ts.os, "replace", lambda a, b: (moves.append((a, b)), real(a, b)))
    store = TerminalSetStore(tmp_path)
    config = TerminalSetStore.config_key(DT, Q, P, VMAX, WMAX, FAST)
    assert store.save(config, (0, 1, 2), None)
    ((src, dst),) = moves
    assert Path(dst) == store.path(config, (0, 1, 2)) and Path(src).parent == Path(dst).parent


def _tetrahedron(scale: float):
    """Unit rows, offsets and the four vertices of a regular tetrahedron around the origin."""
    H = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float) / np.sqrt(3)
    h = np.full(4, scale)
    V = np.array([np.linalg.solve(np.delete(H, i, 0), np.delete(h, i)) for i in range(4)])
    return H, h, V


def test_the_edges_of_a_valid_stored_set(cold, tmp_path):
    """Four rows and four vertices (a simplex) are a valid set; ``max_rows`` rows are allowed,
    one more is not; a zero offset is refused even when every vertex satisfies it."""
    root, _ = cold
    root = _copy(root, tmp_path)
    f = _file(root, TWISTS[0])
    with np.load(f) as z:
        good = {k: z[k] for k in z.files}
    H, h, V = _tetrahedron(0.01)
    np.savez(f, **dict(good, H=H, h=h, vertices=V))
    status, cs = _status(root, TWISTS[0])
    assert status == "hit" and len(cs.h) == 4 and len(cs.vertices) == 4
    np.savez(f, **good)
    store, c = TerminalSetStore(root), _cache(None)
    key = c._key(*TWISTS[0], 0)
    m = len(good["h"])
    assert store.load(c._config, key, c.cell(key), m)[0] == "hit"
    assert store.load(c._config, key, c.cell(key), m - 1)[0] == "rejected:invalid"
    h0 = h.copy()
    h0[0] = 0.0
    np.savez(f, **dict(good, H=H, h=h0, vertices=np.zeros((4, 3))))
    assert _status(root, TWISTS[0])[0] == "rejected:invalid"
    H2 = good["H"][:, :2].copy()  # unit rows of two columns
    H2[np.linalg.norm(H2, axis=1) == 0] = (1.0, 0.0)
    H2 /= np.linalg.norm(H2, axis=1)[:, None]
    for bad in (dict(good, H=H2), dict(good, K=np.full((2, 3), "x"))):
        np.savez(f, **bad)
        assert _status(root, TWISTS[0])[0] == "rejected:invalid"


def test_a_stored_vertex_may_lie_outside_by_the_tolerance_only(cold, tmp_path):
    """The vertex check allows ``h (1 + 1e-6) + 1e-12``: a tetrahedron's vertex pushed out by
    ``delta`` (its three faces then read ``h (1 + delta)``) is kept within that, refused beyond
    (offsets of 1e-6, where the absolute term is as large as the relative, and of 1)."""
    root, _ = cold
    root = _copy(root, tmp_path)
    f = _file(root, TWISTS[0])
    with np.load(f) as z:
        good = {k: z[k] for k in z.files}
    # scale 1e-6: limit 1e-6 + 2e-12, i.e. delta < 2e-6; scale 1: delta < 1e-6 (+ 1e-12)
    for scale, inside, outside in ((1e-6, 1.5e-6, 2.5e-6), (1.0, 0.5e-6, 1.5e-6)):
        H, h, V = _tetrahedron(scale)
        for delta, want in ((inside, "hit"), (outside, "rejected:invalid")):
            W = V.copy()
            W[0] *= 1 + delta
            np.savez(f, **dict(good, H=H, h=h, vertices=W))
            assert _status(root, TWISTS[0])[0] == want, (scale, delta)


def test_integer_weights_are_the_same_configuration(monkeypatch):
    import qpmpc.terminal.cache as tc

    monkeypatch.setattr(tc, "_SHARED", {})
    Qi, Pi = np.eye(3, dtype=int), np.eye(2, dtype=int)
    a = tc.shared_cache(DT, Qi, Pi, VMAX, WMAX, FAST)
    assert tc.shared_cache(DT, Qi.astype(float), Pi.astype(float), VMAX, WMAX, FAST) is a
    assert a.Q.dtype == a.P.dtype == np.float64


def test_the_slowest_speed_with_a_set_and_counters_that_add_up(monkeypatch, tmp_path):
    """``v_min`` itself is looked up (below it is not); two rejected files of one reason and two
    uncertified cells are counted as two."""
    import qpmpc.terminal.cache as tc

    fake = _Failing(tc.build_certified_set, certify_from=FAST.max_level + 1)
    monkeypatch.setattr(tc, "build_certified_set", fake)
    c = _cache(None)
    assert c.lookup(FAST.v_min, 0.0) is None and c.stats.builds == FAST.max_level + 1
    c.lookup(0.3, 0.3)
    assert c.stats.uncertified == 2
    root = tmp_path / "store"
    store = TerminalSetStore(root)
    good = _cache(store)
    good.lookup(*TWISTS[0]), good.lookup(*TWISTS[1])
    for tw in TWISTS:
        _file(root, tw).write_bytes(b"garbage")
    again = _cache(TerminalSetStore(root))
    again.lookup(*TWISTS[0]), again.lookup(*TWISTS[1])
    assert again.stats.disk_rejected == {"corrupt": 2}
