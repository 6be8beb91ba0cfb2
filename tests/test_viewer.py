"""The rerun viewer: recordings written by ``stars view`` and the live renderer, checked with rerun's CLI.

Recordings are read back by the ``rerun`` executable of this environment (``rerun rrd verify``,
``rerun rrd stats`` for the entity paths, ``rerun rrd print -vvv`` for values), so what is
checked is what the viewer will load, compared with hand-computed scenes.
"""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun")

from stars import cli  # noqa: E402
from stars.record import DatasetInfo, Scenario  # noqa: E402
from stars.viewer import latents, scene, style  # noqa: E402
from stars.vocab import ACTIONS  # noqa: E402

RERUN = Path(sys.executable).parent / "rerun"
RATE = 5.0
INFO = DatasetInfo(name="handmade", node_label_vocabs={"cause": ACTIONS, "observed": ACTIONS},
                   graph_label_vocabs={}, rate=RATE, window_steps=40)
EPISODE_STEPS = 100
WINDOW, STRIDE = 40, 20


# --------------------------------------------------------------------------- a hand-made episode

def episode_tracks():
    """Robot along x at 1 m/s; p1 stands at (5, 2); p2 walks along y=-3 at 1 m/s;
    p3 appears at step 30 at x=100 walking up at 0.5 m/s. Returns tracks [4, T, 3], valid [4, T]."""
    t = np.arange(EPISODE_STEPS) / RATE
    tracks = np.zeros((4, EPISODE_STEPS, 3))
    tracks[0, :, 0] = t
    tracks[1, :, :2] = (5.0, 2.0)
    tracks[1, :, 2] = -math.pi / 2
    tracks[2, :, 0], tracks[2, :, 1] = t, -3.0
    tracks[3, :, 0], tracks[3, :, 1], tracks[3, :, 2] = 100.0, 0.5 * t, math.pi / 2
    valid = np.ones((4, EPISODE_STEPS), bool)
    valid[3, :30] = False
    return tracks, valid


CAUSE = np.array([-1, 0, 1, -1])
OBSERVED = np.array([-1, 2, -1, 4])
IDS = ["robot", "p1", "p2", "p3"]
WALLS = np.array([[-1.0, -5.0, 30.0, -5.0], [-1.0, 5.0, 30.0, 5.0]])


def episode_windows(group="ep0", permute_second=True):
    tracks, valid = episode_tracks()
    out = []
    for w, start in enumerate(range(0, EPISODE_STEPS - WINDOW + 1, STRIDE)):
        order = np.arange(4)
        if permute_second and w == 1:  # agents listed in another order: matched by meta ids
            order = np.array([0, 2, 1, 3])
        tau = np.ones(4, int)
        tau[0] = 0
        out.append(Scenario(
            tau=tau[order], tracks=tracks[order, start:start + WINDOW], valid=valid[order, start:start + WINDOW],
            node_labels={"cause": CAUSE[order], "observed": OBSERVED[order]}, walls=WALLS, group=group,
            rate=RATE, t0=start / RATE, meta={"agents": [IDS[k] for k in order]},
        ).validate(INFO))
    return out


def robotless_window():
    rng = np.random.default_rng(3)
    tracks = np.concatenate([rng.normal(size=(3, 40, 2)).cumsum(1) * 0.1, np.zeros((3, 40, 1))], -1)
    return Scenario(tau=np.ones(3, int), tracks=tracks, valid=np.ones((3, 40), bool), group="crowd",
                    rate=RATE, t0=0.0).validate(INFO)


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    from stars.store import write_store

    path = tmp_path_factory.mktemp("viewer") / "handmade.h5"
    windows = episode_windows() + [robotless_window()]
    write_store(path, INFO, windows, splits=["train"] * (len(windows) - 1) + ["val"])
    return path


@pytest.fixture(scope="module")
def run_dir(store_path, tmp_path_factory):
    """A tiny STARS-He run pretrained for one epoch on the hand-made store."""
    import torch

    train = pytest.importorskip("stars.train")
    torch.set_num_threads(1)
    return train.pretrain([str(store_path)], "tiny-he", tmp_path_factory.mktemp("run") / "run", seed=0,
                          epochs=1, progress=False)


# --------------------------------------------------------------------------- reading recordings back

def rrd(*args) -> subprocess.CompletedProcess:
    return subprocess.run([str(RERUN), "rrd", *map(str, args)], capture_output=True, text=True, timeout=60)


def entities(path) -> set[str]:
    res = rrd("stats", path)
    assert res.returncode == 0, res.stderr
    block = res.stdout.split("Num chunks per entity")[1].split("Num chunks per index")[0]
    return set(re.findall(r"^/(\S+):", block, flags=re.M))


def verify(path) -> None:
    res = rrd("verify", path)
    assert res.returncode == 0, res.stderr + res.stdout


def _duration(text: str) -> float:
    m = re.fullmatch(r"P(?:(\d+)D)?(?:T(?:(\d+)H)?(?:(\d+)M)?(?:([\d.]+)S)?)?", text.strip())
    assert m, text
    d, h, mi, s = (float(g) if g else 0.0 for g in m.groups())
    return ((d * 24 + h) * 60 + mi) * 60 + s


def table(path, entity: str) -> list[dict[str, str]]:
    """Rows of every data chunk of ``entity`` (cells as printed), sorted by time."""
    res = rrd("print", "-vvv", "--entity", entity, path)
    assert res.returncode == 0, res.stderr
    rows, header = [], None
    for line in res.stdout.splitlines():
        if "┆" not in line:
            continue
        cells = [c.strip(" │") for c in line.strip().strip("│").split("┆")]
        if cells[0] == "RowId":
            header = cells
        elif header and cells[0].startswith("row_") and len(cells) == len(header):
            rows.append(dict(zip(header, cells, strict=True)))
    return sorted((r for r in rows if "time" in r), key=lambda r: _duration(r["time"]))


def scalars(path, entity) -> tuple[np.ndarray, np.ndarray]:
    rows = table(path, entity)
    t = np.array([_duration(r["time"]) for r in rows])
    v = np.array([float(r["Scalars:scalars"].strip("[]")) for r in rows])
    return t, v


SCENE_ENTITIES = {style.AGENTS, style.HEADINGS, style.TRAILS, style.GRAPH, style.WALLS,
                  style.label_path("cause"), style.label_path("observed"),
                  style.PLOT_DISTANCE, style.PLOT_SPEED_ROBOT, style.PLOT_SPEED_PEOPLE}


# --------------------------------------------------------------------------- array helpers

def test_trails_hand_case():
    xy = np.arange(5, dtype=np.float32)[None, :, None].repeat(2, -1)  # x = y = step
    valid = np.array([[True, True, False, True, True]])
    tr = scene.trails(xy, valid, 3)[0, :, :, 0]
    assert tr[1].tolist() == [0, 0, 1]  # padded with the run's first point
    assert tr[3].tolist() == [3, 3, 3]  # a new run after the gap does not reach back across it
    assert tr[4].tolist() == [3, 3, 4]


def test_speeds_hand_case():
    xy = np.array([[[0, 0], [1, 0], [3, 0], [0, 0], [0, 4]]], np.float32)
    valid = np.array([[True, True, True, False, True]])
    v = scene.speeds(xy, valid, rate=2.0)[0]
    assert v[:3].tolist() == [2.0, 2.0, 4.0]  # first step: forward difference
    assert np.isnan(v[3]) and np.isnan(v[4])  # invalid, and alone after the gap


def test_window_frames_hand_values():
    w = episode_windows()[0]
    f = scene.window_frames(w, INFO)
    t = np.arange(WINDOW) / RATE
    np.testing.assert_allclose(f.min_dist, np.minimum(np.hypot(t - 5, 2), 3.0), atol=1e-5)  # p1, else p2
    np.testing.assert_allclose(f.speed_robot, 1.0, atol=1e-5)
    # people: p1 still, p2 at 1 m/s, then p3 at 0.5 m/s from step 30
    np.testing.assert_allclose(f.speed_people, 0.5, atol=1e-5)  # (0 + 1) / 2, then (0 + 1 + 0.5) / 3
    assert f.n_agents.tolist() == [3] * 30 + [4] * 10
    assert f.n_edges.tolist() == [3] * 30 + [6] * 10  # complete graph over co-valid agents
    assert f.trails.shape == (len(f.pos), int(style.TRAIL_SECONDS * RATE), 2)


def test_attention_sets_edge_widths():
    w = episode_windows()[0]
    a = np.full((4, 4), 1 / 3)
    a[0] = [0, 0.8, 0.1, 0.1]  # the robot attends mostly to p1
    a[1] = [0.8, 0, 0.1, 0.1]
    f = scene.window_frames(w, INFO, attention=a)
    first = f.edge_radius[: f.n_edges[0]]  # step 0: pairs (0,1), (0,2), (1,2)
    assert first[0] > first[1] and first[0] > first[2]
    np.testing.assert_allclose(first[0] / style.GRAPH_RADIUS, 0.8 * 3)


def test_arrange_and_playback_tile_the_timeline():
    ws = episode_windows()
    other = [dataclasses.replace(w, meta={**w.meta, "source": "trial2"}) for w in ws[:2]]
    mine = [dataclasses.replace(w, meta={**w.meta, "source": "trial1"}) for w in ws]
    arranged = scene.arrange(other[::-1] + mine[::-1])
    assert [scene.episode_of(w) for w in arranged] == ["trial1"] * 4 + ["trial2"] * 2
    assert [w.t0 for w in arranged[:4]] == [0.0, 4.0, 8.0, 12.0]
    assert arranged[4].t0 == 20.0 + scene.EPISODE_GAP  # after the first episode's end
    keep = scene.playback_keep(arranged)
    assert [int(k.sum()) for k in keep] == [40, 20, 20, 20, 40, 20]


def test_group_playback_keeps_whole_trails_across_handovers(tmp_path):
    from stars.viewer.recording import open_recording

    with open_recording(tmp_path / "g.rrd", "trails") as rec:
        f = scene.log_scene(rec, INFO, scene.arrange(episode_windows()))
    robot = f.tau == INFO.robot_code
    k = f.trails.shape[1]
    span = np.linalg.norm(f.trails[robot, -1] - f.trails[robot, 0], axis=-1)  # robot: 1 m/s along x
    expected = np.minimum(np.arange(EPISODE_STEPS), k - 1) / RATE
    np.testing.assert_allclose(span, expected, atol=1e-5)  # never shortened at a window handover


def test_arrange_separates_windows_sharing_a_start_time():
    w = episode_windows()[0]
    rollouts = [dataclasses.replace(w, meta={}) for _ in range(3)]  # three rollouts, all at t0 = 0
    arranged = scene.arrange(rollouts)
    assert [a.t0 for a in arranged] == [0.0, 9.0, 18.0]  # 8 s each + the gap
    assert len({scene.episode_of(a) for a in arranged}) == 3
    assert [int(k.sum()) for k in scene.playback_keep(arranged)] == [40, 40, 40]


# --------------------------------------------------------------------------- stars view

def test_view_index_writes_a_verified_recording(store_path, tmp_path, capsys):
    out = tmp_path / "one.rrd"
    assert cli.main(["view", str(store_path), "--index", "0", "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    verify(out)
    assert SCENE_ENTITIES <= entities(out)
    assert len(table(out, style.AGENTS)) == WINDOW
    t, d = scalars(out, style.PLOT_DISTANCE)
    np.testing.assert_allclose(t, np.arange(WINDOW) / RATE, atol=1e-9)
    np.testing.assert_allclose(d, np.minimum(np.hypot(t - 5, 2), 3.0), atol=1e-5)
    assert not list(tmp_path.glob(".*tmp*"))


def test_positions_are_logged_y_flipped_for_rerun_2d_views(store_path, tmp_path):
    """rerun's 2-D views point y down; the scene is logged as (x, -y) so it is not mirrored."""
    import json

    out = tmp_path / "flip.rrd"
    assert cli.main(["view", str(store_path), "--index", "0", "--out", str(out)]) == 0
    first = table(out, style.AGENTS)[0]
    pos = json.loads(first["Points2D:positions"])
    # step 0: robot (0, 0), p1 (5, 2), p2 (0, -3); p3 not yet valid
    np.testing.assert_allclose(pos, [[0, 0], [5, -2], [0, 3]], atol=1e-6)


def test_view_group_plays_windows_in_time_order(store_path, tmp_path):
    out = tmp_path / "group.rrd"
    assert cli.main(["view", str(store_path), "--group", "ep0", "--out", str(out)]) == 0
    verify(out)
    t, v = scalars(out, style.PLOT_SPEED_ROBOT)
    np.testing.assert_allclose(t, np.arange(EPISODE_STEPS) / RATE, atol=1e-9)  # 4 windows, no overlap
    np.testing.assert_allclose(v, 1.0, atol=1e-5)
    _, d = scalars(out, style.PLOT_DISTANCE)
    np.testing.assert_allclose(d, np.minimum(np.hypot(t - 5, 2), 3.0), atol=1e-5)


def test_view_without_robot_has_no_distance_plot(store_path, tmp_path):
    out = tmp_path / "crowd.rrd"
    assert cli.main(["view", str(store_path), "--group", "crowd", "--out", str(out)]) == 0
    verify(out)
    ents = entities(out)
    assert style.AGENTS in ents and style.PLOT_SPEED_PEOPLE in ents
    assert len(table(out, style.PLOT_DISTANCE)) == 0


def test_spawn_opens_the_viewer_on_the_written_file(store_path, tmp_path, monkeypatch):
    import subprocess as sp

    calls = []
    monkeypatch.setattr(sp, "Popen", lambda cmd, **kw: calls.append(cmd))
    out = tmp_path / "spawn.rrd"
    assert cli.main(["view", str(store_path), "--out", str(out), "--spawn"]) == 0
    assert calls == [[str(RERUN), str(out)]] and out.exists()


@pytest.mark.parametrize("argv, needle", [
    (["--index", "99"], "--index 99 out of range"),
    (["--index", "-1"], "out of range"),
    (["--group", "nope"], "--group 'nope': no such group"),
    (["--pca-windows", "1"], "--pca-windows"),
])
def test_bad_index_or_group_exits_2(store_path, tmp_path, capsys, argv, needle):
    out = tmp_path / "bad.rrd"
    assert cli.main(["view", str(store_path), *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
    assert not out.exists()


def test_missing_store_or_output_folder_exits_2(store_path, tmp_path, capsys):
    assert cli.main(["view", str(tmp_path / "none.h5"), "--out", str(tmp_path / "x.rrd")]) == 2
    assert "none.h5" in capsys.readouterr().err
    assert cli.main(["view", str(store_path), "--out", str(tmp_path / "no" / "x.rrd")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert cli.main(["view", str(store_path), "--out", str(tmp_path / "x.mp4")]) == 2
    assert "must end in .rrd" in capsys.readouterr().err


def test_without_rerun_says_how_to_install(store_path, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun -> ImportError
    assert cli.main(["view", str(store_path), "--out", str(tmp_path / "x.rrd")]) == 2
    assert "pip install 'stars-socialnav[viz]'" in capsys.readouterr().err


def test_failed_write_keeps_the_previous_recording(store_path, tmp_path, monkeypatch):
    out = tmp_path / "keep.rrd"
    out.write_bytes(b"previous")

    def boom(*a, **k):
        raise RuntimeError("interrupted")

    monkeypatch.setattr(scene, "log_frames", boom)
    with pytest.raises(RuntimeError):
        cli.main(["view", str(store_path), "--out", str(out)])
    assert out.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.rrd"]


# --------------------------------------------------------------------------- latents

def test_fit_pca_matches_sklearn():
    from sklearn.decomposition import PCA as SkPCA

    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 6)) @ rng.normal(size=(6, 6)) + 3.0
    ours = latents.fit_pca(x, k=2)
    sk = SkPCA(n_components=2).fit(x)
    for a, b in zip(ours.components, sk.components_, strict=True):
        assert abs(abs(a @ b) - 1) < 1e-8  # same directions up to sign
    np.testing.assert_allclose(ours.explained, sk.explained_variance_ratio_, rtol=1e-8)
    np.testing.assert_allclose(np.abs(ours.transform(x)), np.abs(sk.transform(x)), atol=1e-8)


def test_latent_tracks_match_agents_by_id():
    ws = scene.arrange(episode_windows())
    # a made-up projection that encodes the agent id and the window: (id number, window)
    proj = [np.stack([[IDS.index(a) for a in w.meta["agents"]], [k] * 4], axis=1).astype(float)
            for k, w in enumerate(ws)]
    lt = latents.latent_tracks(ws, proj)
    assert [k.rsplit("/", 1)[-1] for k in lt.keys] == sorted(IDS)
    for a, key in enumerate(lt.keys):
        assert (lt.xy[a, :, 0] == IDS.index(key.rsplit("/", 1)[-1])).all()
        assert lt.xy[a, :, 1].tolist() == [0, 1, 2, 3]
    np.testing.assert_allclose(lt.times, [8, 12, 16, 20])  # each window's end
    p1 = lt.keys.index("/p1")
    assert (lt.labels["cause"][p1] == 0).all() and (lt.labels["observed"][p1] == 2).all()


def test_log_latents_writes_the_latent_view(tmp_path):
    from stars.viewer.recording import open_recording

    ws = scene.arrange(episode_windows())
    rng = np.random.default_rng(1)
    mus = [rng.normal(size=(4, 8)) for _ in ws]
    pca = latents.fit_pca(np.concatenate(mus))
    lt = latents.latent_tracks(ws, [pca.transform(m) for m in mus])
    out = tmp_path / "lat.rrd"
    with open_recording(out, "latents", with_latents=True) as rec:
        scene.log_scene(rec, INFO, ws)
        latents.log_latents(rec, INFO, lt, pca)
    verify(out)
    ents = entities(out)
    assert {"latent/agents", "latent/trails", "latent/labels/cause", "latent/labels/observed"} <= ents
    assert SCENE_ENTITIES <= ents
    assert len(table(out, "latent/agents")) == len(ws)


def test_view_with_run_adds_latent_trajectories(store_path, run_dir, tmp_path, capsys):
    out = tmp_path / "run.rrd"
    assert cli.main(["view", str(store_path), "--group", "ep0", "--run", str(run_dir), "--out", str(out)]) == 0
    assert "latent trajectories over 4 windows" in capsys.readouterr().out
    verify(out)
    ents = entities(out)
    assert SCENE_ENTITIES | {"latent/agents", "latent/trails", "latent/labels/cause"} <= ents
    assert len(table(out, "latent/agents")) == 4  # one latent position per window of the episode


def test_encoded_latents_match_stars_encode(store_path, run_dir):
    from stars.encode import encode_store
    from stars.store import Store
    from stars.viewer.cli import encode_for_view

    with Store(store_path) as st:
        enc, pca = encode_for_view(run_dir, st, [2, 0], pca_windows=10, seed=0, batch_size=2)
    ref = encode_store(run_dir, store_path, batch_size=3)
    for w, mu in zip([2, 0], enc.mu, strict=True):
        rows = ref.window == w
        np.testing.assert_allclose(mu, ref.mu[rows][np.argsort(ref.node[rows])], atol=1e-5)
    for a in enc.attention:  # attention normalises over the sources of each destination
        sums = a.sum(axis=1)
        np.testing.assert_allclose(sums[sums > 0], 1.0, atol=1e-5)
    assert pca.components.shape == (2, ref.mu.shape[1])


def test_run_of_another_dataset_exits_2(run_dir, tmp_path, capsys):
    from stars.store import write_store

    other = dataclasses.replace(INFO, name="other")
    path = write_store(tmp_path / "other.h5", other, episode_windows(), splits=["train"] * 4)
    assert cli.main(["view", str(path), "--run", str(run_dir), "--out", str(tmp_path / "x.rrd")]) == 2
    assert "'other' is not one the run" in capsys.readouterr().err


def test_bad_run_folder_exits_2(store_path, tmp_path, capsys):
    assert cli.main(["view", str(store_path), "--run", str(tmp_path / "norun"), "--out", str(tmp_path / "x.rrd")]) == 2
    assert "norun" in capsys.readouterr().err


# --------------------------------------------------------------------------- live renderer

def test_live_renderer_writes_each_step(tmp_path):
    from sim.render_rerun import RerunRenderer

    tracks, valid = episode_tracks()
    xy = np.where(valid[..., None], tracks[..., :2], np.nan)
    out = tmp_path / "live.rrd"
    r = RerunRenderer(WALLS, ["robot", "human", "human", "human"], np.array([0.3, 0.25, 0.25, 0.25]),
                      "handmade episode", path=out)
    steps = 50
    for k in range(steps):
        r.log(k / RATE, xy[:, k], tracks[:, k, 2], {"cause": CAUSE, "observed": OBSERVED})
    r.close()
    verify(out)
    assert SCENE_ENTITIES <= entities(out)
    assert len(table(out, style.AGENTS)) == steps
    t, v = scalars(out, style.PLOT_SPEED_ROBOT)
    assert len(v) == steps - 1  # a speed needs two steps
    np.testing.assert_allclose(v, 1.0, atol=1e-5)
    t, d = scalars(out, style.PLOT_DISTANCE)
    np.testing.assert_allclose(d, np.minimum(np.hypot(t - 5, 2), 3.0), atol=1e-5)
    assert len(t) == steps


def test_live_renderer_rejects_mismatched_types():
    from sim.render_rerun import RerunRenderer

    with pytest.raises(ValueError, match="one type per agent"):
        RerunRenderer(np.zeros((0, 4)), ["robot", "human"], np.ones(3), "x", path="unused.rrd")


# --------------------------------------------------------------------------- real data

def test_view_real_navwareset_scene(tmp_path):
    from stars.commands.datadir import missing_data_message, real_dir
    from stars.datasets import navwareset as nv
    from stars.store import write_store

    root = real_dir("navwareset")
    if root is None:
        pytest.skip(missing_data_message("navwareset"))
    info, windows, _ = nv.load(root, scenes=[1], labels=True)
    store = tmp_path / "nav.h5"
    write_store(store, info, windows)
    out = tmp_path / "nav.rrd"
    assert cli.main(["view", str(store), "--group", "scene01", "--out", str(out)]) == 0
    verify(out)
    ents = entities(out)
    assert {style.AGENTS, style.GRAPH, style.TRAILS, style.label_path("observed"), style.PLOT_DISTANCE} <= ents
    # every trial (source file) plays once, end to end: its windows tile [0, last start + T)
    ends = {}
    for w in windows:
        ends[w.meta["source"]] = max(ends.get(w.meta["source"], 0), w.meta["start_step"] + w.num_steps)
    assert len(table(out, style.AGENTS)) == sum(ends.values())
    t, v = scalars(out, style.PLOT_SPEED_ROBOT)
    assert np.all(np.diff(t) > 0) and 0.05 < np.median(v) < 2.0  # a robot walking pace, in m/s


# --------------------------------------------------------------------------- the simulator

def test_view_generated_store(tmp_path):
    generate = pytest.importorskip("sim.generate")
    store = generate.generate_store(generate.GenerateConfig(out=tmp_path / "gen.h5", count=3, seed=0, progress=False,
                                                            summary_file=False)).path
    from stars.store import Store

    with Store(store) as st:
        w, group = st[1], st.groups[1]
    out = tmp_path / "gen.rrd"
    assert cli.main(["view", str(store), "--group", str(group), "--out", str(out)]) == 0
    verify(out)
    assert SCENE_ENTITIES <= entities(out)
    assert len(table(out, style.AGENTS)) == w.num_steps  # one row per step, empty where nobody is seen


def test_env_render_mode_rerun_streams_the_episode(tmp_path):
    env_mod = pytest.importorskip("sim.env")
    out = tmp_path / "episode.rrd"
    env = env_mod.CrowdEnv(family="circular_crossing", max_cycles=12, render_mode="rerun", rerun_path=str(out))
    env.reset(seed=0)
    for _ in range(12):
        env.step_array(np.zeros((len(env.possible_agents), 2)))
    env.close()
    verify(out)
    expected = SCENE_ENTITIES - {style.label_path("observed")} - (set() if len(env.walls) else {style.WALLS})
    assert expected <= entities(out)
    assert len(table(out, style.AGENTS)) == 13  # the reset state and 12 steps
