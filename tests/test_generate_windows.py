"""`stars generate --windows-per-episode K --stride S`: K windows of one simulated episode as one
group, each labelled on its own span; determinism over workers and shards; the viewer's view."""

import json

import numpy as np
import pytest

import sim.generate as gen
from sim.executors import SerialExecutor, generate_sharded, split_range
from sim.rollout import Rollout, engaged_between
from sim.windows import simulate_batch, window_of
from stars.cli import main
from stars.labels import label_actions
from stars.store import Store, merge_stores
from stars.vocab import ACTIONS

FAMS = "frontal_approach,pedestrian_overtaking,following_leading,intersection"
MULTI = dict(scenarios=FAMS, windows_per_episode=3, stride=4.0, progress=False)  # 8 s windows at 5 Hz


def generate(out, **kw):
    kw.setdefault("progress", False)
    return gen.generate_store(gen.GenerateConfig(out=out, **kw)).path


def read(path):
    with Store(path) as st:
        return [st[i] for i in range(len(st))], st.splits.copy()


def test_whole_span_engagement_is_the_rollouts(tmp_path):
    """Property: over the whole rollout the per-span rule is the behaviour's own ``engaged``."""
    cfg = gen.WindowSettings(scenarios=tuple(FAMS.split(",")), seed=3)
    worker = gen._Worker(cfg)
    specs = [worker._episode(i)[3] for i in range(12)]
    for ro in simulate_batch(specs, 5.0, 8.0):
        assert np.array_equal(engaged_between(ro, 0, ro.tracks.shape[1] - 1), ro.engaged)
        assert window_of(ro, 0, ro.tracks.shape[1]) is ro
        assert (np.diff(ro.acted, axis=1) >= 0).all()  # cumulative seconds


def _hand_rollout():
    """Robot, a yielder that acts 2 s during the first 4 s, an overtaker that gets ahead at 6 s."""
    t = 41  # 8 s at 5 Hz
    time = np.arange(t) / 5.0
    acted = np.zeros((3, t))
    acted[1] = np.minimum(time, 2.0)  # in charge from 0 s to 2 s
    passed = np.zeros((3, t), bool)
    passed[2] = time >= 6.0
    return Rollout(tracks=np.zeros((3, t, 3)), valid=np.ones((3, t), bool), types=["robot", "human", "human"],
                   modes=np.array([-1, ACTIONS.index("yield"), ACTIONS.index("overtake")]),
                   engaged=np.array([False, True, True]), goals=np.zeros((3, 2)), walls=np.zeros((0, 4)),
                   robot_attrs=np.zeros(592, np.float32), rate=5.0, robot_return=0.0, contacts=0,
                   acted=acted, passed=passed, min_expressed=1.5)


def test_engagement_is_counted_inside_the_window_hand_case():
    ro = _hand_rollout()
    assert engaged_between(ro, 0, 20).tolist() == [False, True, False]  # 0-4 s: yields 2 s; not yet ahead
    assert engaged_between(ro, 5, 25).tolist() == [False, False, False]  # 1-5 s: yields 1 s; ahead only at 6 s
    assert engaged_between(ro, 20, 40).tolist() == [False, False, True]  # 4-8 s: no yield; gets ahead at 6 s
    assert engaged_between(ro, 35, 40).tolist() == [False, False, False]  # 7-8 s: ahead already at its start


def test_windows_are_consecutive_cuts_of_one_episode(tmp_path):
    p = generate(tmp_path / "m.h5", count=8, seed=1, **MULTI)
    ws, splits = read(p)
    fams = [w.meta["family"] for w in ws]
    # 8 windows, 3 per episode: episodes 0, 1 whole, episode 2 cut to its first 2 windows
    assert [w.group for w in ws] == [f"{fams[i]}/{i // 3}" for i in range(8)]
    assert [w.t0 for w in ws] == [0.0, 4.0, 8.0] * 2 + [0.0, 4.0]
    assert [w.meta["index"] for w in ws] == list(range(8))
    assert all(w.tracks.shape[1] == 40 for w in ws)
    for g in {w.group for w in ws}:  # an episode never straddles splits
        assert len({s for w, s in zip(ws, splits, strict=True) if w.group == g}) == 1
    # independent: roll episode 1 out by hand for 16 s and cut it
    settings = gen.WindowSettings(scenarios=tuple(FAMS.split(",")), seed=1)
    rng, fam, focus, spec, _ = gen._Worker(settings)._episode(1)
    (ro,) = simulate_batch([spec], 5.0, 16.0)
    for k in range(3):
        w = ws[3 + k]
        cut = slice(20 * k, 20 * k + 40)
        assert np.array_equal(w.tracks, ro.tracks[:, cut].astype(np.float32))  # the store keeps float32
        assert np.array_equal(w.valid, ro.valid[:, cut])
        # observed labels from the window's own tracks
        assert np.array_equal(w.node_labels["observed"], label_actions(ro.tracks[:, cut], ro.valid[:, cut], 0, 5.0))
        eng = engaged_between(ro, 20 * k, 20 * k + 39)
        cause = np.where(eng, ro.modes, ACTIONS.index("not_consider"))
        lab = w.node_labels["observed"] >= 0
        assert np.array_equal(w.node_labels["cause"][1:][lab[1:]], cause[1:][lab[1:]])
        assert w.meta["engaged"] == eng.tolist()
    # overlapping windows (stride 4 s < window 8 s) share their 4 s
    assert np.array_equal(ws[0].tracks[:, 20:], ws[1].tracks[:, :20])


def test_count_is_windows_and_the_last_episode_is_a_prefix(tmp_path):
    a, _ = read(generate(tmp_path / "a.h5", count=7, seed=2, **MULTI))
    b, _ = read(generate(tmp_path / "b.h5", count=9, seed=2, **MULTI))
    assert len(a) == 7 and len(b) == 9
    assert all(x.equals(y) for x, y in zip(a, b[:7], strict=False))


def test_one_window_per_episode_is_todays_output(tmp_path):
    base = generate(tmp_path / "a.h5", scenarios=FAMS, count=4, seed=0)
    same = generate(tmp_path / "b.h5", scenarios=FAMS, count=4, seed=0, windows_per_episode=1, stride=2.0)
    assert base.read_bytes() == same.read_bytes()


def test_same_bytes_over_workers_shards_and_executor(tmp_path):
    one = generate(tmp_path / "one.h5", count=10, seed=5, **MULTI)
    two = generate(tmp_path / "two.h5", count=10, seed=5, workers=2, **MULTI)
    assert one.read_bytes() == two.read_bytes()
    # shards cut in the middle of an episode (window 4 is episode 1's second) still merge exactly
    s0 = generate(tmp_path / "s0.h5", count=10, seed=5, index_range="0:4", **MULTI)
    s1 = generate(tmp_path / "s1.h5", count=10, seed=5, index_range="4:10", **MULTI)
    merged = merge_stores([s0, s1], tmp_path / "merged.h5")
    assert one.read_bytes() == merged.read_bytes()
    sharded = generate_sharded(tmp_path / "sharded.h5", SerialExecutor(), shards=3, count=10, seed=5, **MULTI)
    assert one.read_bytes() == sharded.path.read_bytes()
    assert (tmp_path / "one.h5.summary.json").read_bytes() == (tmp_path / "sharded.h5.summary.json").read_bytes()


def test_executor_shards_align_to_episodes():
    assert split_range(0, 10, 3, align=3) == [(0, 3), (3, 6), (6, 10)]
    assert split_range(0, 12, 4, align=3) == [(0, 3), (3, 6), (6, 9), (9, 12)]
    assert split_range(0, 4, 8, align=3) == [(0, 3), (3, 4)]  # never an empty shard


@pytest.mark.parametrize("args, needle", [
    (["--windows-per-episode", "0"], "--windows-per-episode"),
    (["--windows-per-episode", "2", "--stride", "0"], "--stride"),
    (["--windows-per-episode", "2", "--stride", "0.3"], "--stride: 0.3 s at 5 Hz"),
    (["--windows-per-episode", "1000", "--stride", "8"], "--windows-per-episode"),
])
def test_bad_window_options_exit_2(tmp_path, capsys, args, needle):
    rc = main(["generate", "--out", str(tmp_path / "x.h5"), "--count", "2", "--no-progress"] + args)
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.h5").exists()


def test_viewer_gets_k_latent_points_per_agent_in_time_order(tmp_path):
    """What `stars view --run` draws: each agent of a group has one latent point per window."""
    from stars.viewer import latents, scene
    from stars.viewer.cli import select_windows

    p = generate(tmp_path / "m.h5", count=6, seed=1, **MULTI)
    with Store(p) as st:
        group = st.groups[3]
        _, episode_idx, _ = select_windows(st, None, str(group))
        ws = scene.arrange([st[i] for i in episode_idx])
    assert len(ws) == 3
    # a made-up projection: (agent index, window start)
    lt = latents.latent_tracks(ws, [np.stack([np.arange(w.num_agents), np.full(w.num_agents, w.t0)], 1)
                                    for w in ws])
    assert len(lt.keys) == ws[0].num_agents  # the same agents in every window, matched across them
    assert lt.present.all() and lt.present.shape == (ws[0].num_agents, 3)
    assert np.all(np.diff(lt.times) > 0)  # in time order
    np.testing.assert_allclose(lt.times, [8.0, 12.0, 16.0])  # each window's end
    for a in range(len(lt.keys)):
        assert lt.xy[a, :, 1].tolist() == [0.0, 4.0, 8.0]


def test_windows_after_everyone_left_are_counted_not_written(tmp_path, capsys):
    """frontal_approach pedestrians walk out of a 32 s episode well before its end."""
    rc = main(["generate", "--out", str(tmp_path / "e.h5"), "--count", "8", "--no-progress", "--scenarios",
               "frontal_approach", "--windows-per-episode", "4", "--stride", "8"])
    err = capsys.readouterr().err
    assert rc == 0 and "were not written" in err
    summary = json.loads((tmp_path / "e.h5.summary.json").read_text())
    ws, _ = read(tmp_path / "e.h5")
    assert summary["windows"] == len(ws) and summary["empty_windows"] == 8 - len(ws) > 0
    for w in ws:  # every written window sees the robot and a pedestrian together
        assert (w.valid.sum(axis=0) >= 2).any()
    # the skipped ones are exactly those: the same episodes cut by hand
    settings = gen.WindowSettings(scenarios=("frontal_approach",), seed=0)
    worker = gen._Worker(settings)
    kept = []
    for e, ro in enumerate(simulate_batch([worker._episode(e)[3] for e in range(2)], 5.0, 32.0)):
        kept += [4 * e + k for k in range(4) if (ro.valid[:, 40 * k:40 * k + 40].sum(0) >= 2).any()]
    assert [w.meta["index"] for w in ws] == kept
