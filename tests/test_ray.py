"""`stars generate --executor ray`: shards on a local Ray instance merge into the local run's bytes.

The sharded path itself (ranges, empty shards, summaries, interruption) is tested in-process
with the serial executor, which needs no Ray.
"""

import hashlib
import importlib.util
import sys
from pathlib import Path

import pytest
from disagreement import seed_with_disagreement

import sim.generate as gen
from sim.executors import SerialExecutor, generate_sharded, split_range
from stars.cli import main
from stars.store import Store

FAMS = "frontal_approach,pedestrian_overtaking,following_leading,intersection"
HAS_RAY = importlib.util.find_spec("ray") is not None
needs_ray = pytest.mark.skipif(not HAS_RAY, reason="ray is not installed (the ray extra: pip install 'stars-socialnav[ray]')")


def sha(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def local_store(path, **kw) -> Path:
    """A local (reference) run of ``stars generate``."""
    return gen.generate_store(gen.GenerateConfig(out=path, **kw)).path


def test_split_range_covers_in_order():
    assert split_range(0, 10, 3) == [(0, 3), (3, 6), (6, 10)]
    assert split_range(5, 7, 8) == [(5, 6), (6, 7)]  # never an empty shard
    assert split_range(2, 3, 1) == [(2, 3)]


@pytest.mark.parametrize("shards, kw", [(4, {}), (3, {"index_range": "2:9"}), (6, {"agree_only": True})])
def test_serial_shards_give_the_local_bytes(tmp_path, shards, kw):
    local = local_store(tmp_path / "local.h5", scenarios=FAMS, count=10, seed=2, progress=False, **kw)
    sharded = generate_sharded(tmp_path / "sharded.h5", SerialExecutor(), shards=shards, scenarios=FAMS, count=10,
                               seed=2, progress=False, **kw)
    assert sha(local) == sha(sharded.path)
    assert sha(f"{local}.summary.json") == sha(f"{sharded.path}.summary.json")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["local.h5", "local.h5.summary.json", "sharded.h5",
                                                          "sharded.h5.summary.json"]  # no shard left behind


def test_agree_only_with_shards_that_keep_nothing(tmp_path):
    # one window per shard: some shards keep none under --agree-only (not an error for the run):
    # the whole catalogue with the families' own robots, with a seed some of whose first 10 disagree
    seed = seed_with_disagreement(tmp_path / "search", first=10, robot_style="family")
    kw = dict(count=10, seed=seed, agree_only=True, progress=False, robot_style="family")
    res = gen.generate_store(gen.GenerateConfig(out=tmp_path / "local.h5", **kw))
    dropped = res.summary.dropped
    assert dropped > 0
    sharded = generate_sharded(tmp_path / "sharded.h5", SerialExecutor(), shards=10, **kw)
    assert sha(res.path) == sha(sharded.path) and sharded.summary.dropped == dropped


def test_interrupted_sharded_run_leaves_nothing(tmp_path, monkeypatch):
    keep = local_store(tmp_path / "s.h5", scenarios=FAMS, count=2, seed=0, progress=False)
    before = keep.read_bytes()
    real, calls = gen.to_scenario, {"n": 0}

    def boom(*a, **k):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(gen, "to_scenario", boom)  # called once per window
    with pytest.raises(KeyboardInterrupt):
        generate_sharded(tmp_path / "s.h5", SerialExecutor(), shards=4, scenarios=FAMS, count=8, seed=9, progress=False)
    assert keep.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5", "s.h5.summary.json"]


def test_address_needs_the_ray_executor(tmp_path, capsys):
    rc = main(["generate", "--out", str(tmp_path / "x.h5"), "--count", "2", "--no-progress", "--address", "auto"])
    err = capsys.readouterr().err
    assert rc == 2 and "--address" in err and "Traceback" not in err and not (tmp_path / "x.h5").exists()


def test_missing_ray_is_a_clear_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    rc = main(["generate", "--out", str(tmp_path / "x.h5"), "--count", "2", "--no-progress", "--executor", "ray"])
    err = capsys.readouterr().err
    assert rc == 2 and "pip install" in err and "ray" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


@needs_ray
def test_ray_cli_run_is_byte_identical_to_a_local_run(tmp_path, capsys):
    import ray

    assert not ray.is_initialized()
    local = local_store(tmp_path / "local.h5", scenarios=FAMS, count=16, seed=5, progress=False)
    # the executor starts a local Ray instance (shipping the code as a cluster run does) and stops it
    rc = main(["generate", "--out", str(tmp_path / "ray.h5"), "--scenarios", FAMS, "--count", "16", "--seed", "5",
               "--executor", "ray", "--no-progress"])
    out = capsys.readouterr().out
    assert rc == 0 and "wrote" in out and "agree" in out
    assert not ray.is_initialized()
    assert sha(local) == sha(tmp_path / "ray.h5")
    assert sha(f"{local}.summary.json") == sha(tmp_path / "ray.h5.summary.json")
    with Store(tmp_path / "ray.h5") as st:
        assert len(st) == 16 and [st[i].meta["index"] for i in range(16)] == list(range(16))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["local.h5", "local.h5.summary.json", "ray.h5",
                                                          "ray.h5.summary.json"]


@pytest.fixture(scope="module")
def ray_session():
    """A small local Ray instance for this module's tests, stopped afterwards."""
    if not HAS_RAY:
        pytest.skip("ray is not installed (the ray extra: pip install 'stars-socialnav[ray]')")
    import contextlib
    import sys

    import ray

    # Ray's log handler keeps the stderr it sees at init: give it the process's own, not the
    # capture of whichever test starts the module fixture (closed after that test, so a later
    # Ray warning would print a "--- Logging error ---" traceback into another test's capture)
    with contextlib.redirect_stderr(sys.__stderr__):
        ray.init(num_cpus=2, include_dashboard=False, object_store_memory=80 * 1024**2, logging_level="WARNING")
    yield ray
    ray.shutdown()


@needs_ray
def test_ray_index_range_shard_and_many_shards(tmp_path, ray_session):
    from sim.executors import RayExecutor

    local = local_store(tmp_path / "local.h5", scenarios=FAMS, count=20, seed=1, index_range="3:11",
                               progress=False)
    on_ray = generate_sharded(tmp_path / "ray.h5", RayExecutor(), shards=8, scenarios=FAMS, count=20, seed=1,
                              index_range="3:11", progress=False)
    assert sha(local) == sha(on_ray.path) and ray_session.is_initialized()  # a running session is left running


@needs_ray
def test_a_failing_ray_task_is_a_one_line_error(tmp_path, capsys, ray_session):
    rc = main(["generate", "--out", str(tmp_path / "x.h5"), "--count", "4", "--no-progress", "--executor", "ray",
               "--scenarios", "no_such_family"])
    err = capsys.readouterr().err
    assert rc == 2 and "--scenarios" in err and "no_such_family" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
