"""Observed pedestrian-pedestrian pair labels (stars.pair_labels): hand-built windows for each
relation and its negatives, at three sampling rates; invalid steps; rigid-motion invariance and
permutation equivariance; the store's pair-label layout; agreement with the annotated groups of
OpenTraj's ETH/UCY scenes (skipped when the data is absent)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from stars.commands.datadir import missing_data_message, real_dir
from stars.errors import RecordError
from stars.pair_labels import (
    FOLLOWS,
    NO_YES,
    PAIR_LABELS,
    YIELDS_TO,
    PairLabelParams,
    explain_pair_labels,
    follows,
    observed_pair_labels,
    same_group,
    yields_to,
)
from stars.record import DatasetInfo, Scenario
from stars.vocab import SAME_GROUP

RATES = (2.5, 5.0, 10.0)
DURATION = 8.0
OPENTRAJ = real_dir("opentraj_ethucy")


# --------------------------------------------------------------------------- hand-built windows


def times(rate):
    return np.arange(int(round(DURATION * rate))) / rate


def build(paths, rate, valid=None):
    """``paths``: functions of time (s) -> ``(x, y)`` arrays; heading column 0 (never read for
    agents that move)."""
    t = times(rate)
    xy = np.stack([np.stack(np.broadcast_arrays(*f(t)), -1) for f in paths])
    tracks = np.concatenate([xy, np.zeros(xy.shape[:2] + (1,))], -1)
    return tracks, np.ones(xy.shape[:2], bool) if valid is None else valid(t)


def walk(x0, y0, vx, vy):
    return lambda t: (x0 + vx * t, y0 + vy * t)


def stands(x0, y0):
    return lambda t: (x0 + 0 * t, y0 + 0 * t)


def speed_profile(x0, y0, knots, speeds):
    """Walks along +x with a piecewise-linear speed (knots in s); position integrated exactly."""
    knots, speeds = np.asarray(knots, float), np.asarray(speeds, float)
    seg = np.diff(knots) * (speeds[1:] + speeds[:-1]) / 2
    cum = np.concatenate([[0.0], np.cumsum(seg)])

    def pos(t):
        k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
        dt = t - knots[k]
        a = (speeds[k + 1] - speeds[k]) / (knots[k + 1] - knots[k])
        return x0 + cum[k] + speeds[k] * dt + a * dt**2 / 2, y0 + 0 * t

    return pos


# a yielder: walks +x at 1.2 m/s, slows from 1.45 s and stands from 2.55 s (at x ~ -0.6) to
# 4.45 s, then walks on; knots off every sampling grid, so that no sample sits on a threshold
YIELDER = speed_profile(-3.0, 0.0, [0, 1.45, 2.55, 4.45, 5.55, DURATION], [1.2, 1.2, 0, 0, 1.2, 1.2])
CROSSER = walk(0.0, -3.5, 0.0, 1.2)  # crosses the yielder's path at x = 0, t = 2.92 s


def labels(paths, rate, **kw):
    return observed_pair_labels(*build(paths, rate, **kw), rate)


@pytest.mark.parametrize("rate", RATES)
def test_side_by_side_walkers_are_one_group_both_ways(rate):
    out = labels([walk(-4, 0, 1.2, 0), walk(-4, 0.8, 1.2, 0)], rate)
    assert out[SAME_GROUP].tolist() == [[-1, 1], [1, -1]]
    assert out[FOLLOWS].tolist() == [[-1, 0], [0, -1]]  # side by side: nobody on the other's path
    assert out[YIELDS_TO].tolist() == [[-1, 0], [0, -1]]
    assert all(v.dtype == np.int8 for v in out.values())


@pytest.mark.parametrize("rate", RATES)
def test_groups_need_proximity_and_coherent_velocity(rate):
    out = labels([walk(-4, 0, 1.2, 0),
                  walk(2.0, -4, 0, 1.2),       # crosses at right angles (passes 2 m ahead)
                  walk(-4, 4.0, 1.2, 0),       # same velocity, 4 m away
                  walk(4, 0.8, -1.2, 0),       # close lane, opposite direction (passes by)
                  walk(-4, -0.7, 0.6, 0)],     # starts beside, half the speed
                 rate)
    g = out[SAME_GROUP]
    assert (g[0, 1:] == 0).all() and (g[1:, 0] == 0).all()
    assert np.array_equal(g, g.T)


@pytest.mark.parametrize("rate", RATES)
def test_standing_together_is_a_group_too(rate):
    # velocity coherence includes standing still side by side (groups.txt marks such groups)
    assert labels([stands(0, 0), stands(0.7, 0.3)], rate)[SAME_GROUP].tolist() == [[-1, 1], [1, -1]]


@pytest.mark.parametrize("rate", RATES)
def test_follower_behind_on_the_leaders_path(rate):
    leader, follower = walk(-3, 0, 1.2, 0), walk(-4.5, 0, 1.2, 0)  # 1.5 m behind
    f = labels([leader, follower], rate)[FOLLOWS]
    assert f[1, 0] == 1 and f[0, 1] == 0


def bend(s):
    """A path along +x to the origin, a quarter circle of radius 2 m left, then +y (arc length s)."""
    s = np.asarray(s, float)
    arc = np.clip(s, 0, np.pi)  # the quarter circle is pi m long
    x = np.where(s < 0, s, 2 * np.sin(arc / 2))
    y = np.where(s < 0, 0.0, 2 - 2 * np.cos(arc / 2)) + np.maximum(s - np.pi, 0)
    return x, y


@pytest.mark.parametrize("rate", RATES)
def test_follower_round_a_corner(rate):
    # on the leader's path, not on a straight line behind it: headings differ in the turn
    leader = lambda t: bend(1.2 * t - 4.0)  # noqa: E731
    follower = lambda t: bend(1.2 * t - 5.5)  # noqa: E731
    ev = explain_pair_labels(*build([leader, follower], rate), rate)
    assert ev[FOLLOWS][1, 0] == 1 and ev[FOLLOWS][0, 1] == 0


@pytest.mark.parametrize("rate", RATES)
def test_not_following(rate):
    leader = walk(-3, 0, 1.2, 0)
    paths = [leader,
             walk(-4.5, 1.0, 1.2, 0),   # 1.5 m behind, 1 m aside: a parallel lane
             walk(-8.0, -0.1, 1.2, 0),  # on the path, 5 m behind: beyond a following distance
             walk(5, 0.1, -1.2, 0),     # on the line, head-on
             walk(-0.5, -4, 0, 1.2)]    # crosses the leader's path right after it
    f = labels(paths, rate)[FOLLOWS]
    assert (f[1:, 0] == 0).all() and (f[0, 1:] == 0).all()


@pytest.mark.parametrize("rate", RATES)
def test_never_following_both_ways(rate):
    # the second starts 2 m behind the first, walks faster and passes it at 4 s: it was on the
    # first one's path for ~2.8 s, then the first is on its path for ~3.6 s; the longer run wins
    out = explain_pair_labels(*build([walk(-3, 0, 1.0, 0), walk(-5, 0.05, 1.5, 0)], rate), rate)
    run = out["follow_run_s"]
    assert run[0, 1] >= 2.0 and run[1, 0] >= 2.0 and run[0, 1] > run[1, 0]
    assert out[FOLLOWS][0, 1] == 1 and out[FOLLOWS][1, 0] == 0


@pytest.mark.parametrize("rate", RATES)
def test_stopping_while_another_crosses_in_front_is_yielding(rate):
    y = labels([YIELDER, CROSSER], rate)[YIELDS_TO]
    assert y[0, 1] == 1 and y[1, 0] == 0


@pytest.mark.parametrize("rate", RATES)
def test_not_yielding(rate):
    cases = {
        "no crosser, a bystander walking by": [YIELDER, walk(-6, 6, 1.2, 0)],
        "crosser passes behind": [YIELDER, walk(-6.0, -3.5, 0, 1.2)],
        "no slowdown": [walk(-3, 0, 1.2, 0), walk(3.0, -3.5, 0, 1.2)],
        "stopped long before the crosser came": [
            speed_profile(-3.0, 0.0, [0, 0.45, 1.05, DURATION], [1.2, 1.2, 0, 0]),
            walk(0.5, -8.5, 0, 1.2)],
    }
    for name, paths in cases.items():
        y = labels(paths, rate)[YIELDS_TO]
        assert (y[~np.eye(2, dtype=bool)] == 0).all(), name


def test_yield_evidence():
    ev = explain_pair_labels(*build([YIELDER, CROSSER], 5.0), 5.0)
    assert ev["yield_crossed"][0, 1] and not ev["yield_crossed"][1, 0]
    assert ev["yield_slow_s"][0, 1] >= 1.0 and ev["yield_slow_s"][1, 0] == 0


# --------------------------------------------------------------------------- invalid steps


def test_pairs_seen_together_too_briefly_get_no_label():
    # the third person is seen for 1.6 s only; the first two never at once (-1 although the
    # second walks on the first one's path)
    def valid(t):
        return np.stack([t < 3.9, t >= 4.1, (t >= 1.0) & (t < 2.6)])

    tracks, v = build([walk(-3, 0, 1.2, 0), walk(-3, 0, 1.2, 0), walk(-3, 0.8, 1.2, 0)], 5.0, valid)
    for name, lab in observed_pair_labels(tracks, v, 5.0).items():
        assert (lab == -1).all(), name


def test_values_at_invalid_steps_are_never_read():
    paths = [walk(-4, 10, 1.2, 0), walk(-4, 10.8, 1.2, 0), walk(-5.5, 10, 1.2, 0), YIELDER, CROSSER]
    tracks, valid = build(paths, 5.0)
    for i, t in ((1, 12), (1, 13), (1, 30), (2, 35), (3, 5), (4, 25), (4, 39)):
        valid[i, t] = False
    ref = observed_pair_labels(np.where(valid[..., None], tracks, 0.0), valid, 5.0)
    for junk in (np.nan, 1e6, -3.0):
        got = observed_pair_labels(np.where(valid[..., None], tracks, junk), valid, 5.0)
        for k in ref:
            assert np.array_equal(got[k], ref[k]), (k, junk)
    assert ref[SAME_GROUP][0, 1] == 1 and ref[FOLLOWS][2, 0] == 1 and ref[YIELDS_TO][3, 4] == 1


def test_a_group_seen_half_the_window_is_judged_on_the_shared_half():
    def valid(t):
        return np.stack([np.ones_like(t, bool), t >= 4.0, np.ones_like(t, bool)])

    # the second person walks beside the first only while seen; before, the values are wild
    def beside(t):
        x, y = -4 + 1.2 * t, 0.8 + 0 * t
        return np.where(t >= 4.0, x, 40 - 10 * t), np.where(t >= 4.0, y, -20.0)

    g = labels([walk(-4, 0, 1.2, 0), beside, walk(-4, 5, -0.5, 0.7)], 5.0, valid=valid)[SAME_GROUP]
    assert g[0, 1] == 1 and g[1, 0] == 1 and g[0, 2] == 0


# --------------------------------------------------------------------------- properties


def random_scene(seed, rate=5.0):
    """The canonical relations, far apart, plus random walkers (some standing, some noisy,
    with holes in their validity)."""
    rng = np.random.default_rng(seed)
    paths = [walk(-4, 0, 1.2, 0), walk(-4, 0.8, 1.2, 0),          # a group
             walk(-3, 20, 1.2, 0), walk(-4.7, 20, 1.2, 0),        # a follower, 1.7 m behind
             lambda t: (YIELDER(t)[0], YIELDER(t)[1] + 40),       # a yielder and its crosser
             lambda t: (CROSSER(t)[0], CROSSER(t)[1] + 40)]
    tracks, valid = build(paths, rate)
    k, t = 6, tracks.shape[1]
    start = rng.uniform(-6, 6, (k, 1, 2)) + np.array([0, 20.0])
    vel = rng.uniform(-1.4, 1.4, (k, 1, 2)) * (rng.random((k, 1, 1)) > 0.2)
    xy = start + vel * times(rate)[None, :, None] + rng.normal(0, 0.03, (k, t, 2))
    extra = np.concatenate([xy, rng.uniform(-3, 3, (k, t, 1))], -1)
    tracks = np.concatenate([tracks, extra])
    valid = np.concatenate([valid, rng.random((k, t)) > 0.15])
    return tracks, valid


def rigid(tracks, angle, shift, mirror):
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]]) @ (np.diag([1.0, -1.0]) if mirror else np.eye(2))
    xy = tracks[..., :2] @ rot.T + shift
    u = np.stack([np.cos(tracks[..., 2]), np.sin(tracks[..., 2])], -1) @ rot.T
    head = np.arctan2(u[..., 1], u[..., 0])
    return np.concatenate([xy, head[..., None]], -1)


def test_random_scene_carries_every_relation():
    for seed in range(4):
        out = observed_pair_labels(*random_scene(seed), 5.0)
        assert out[SAME_GROUP][0, 1] == 1 and out[FOLLOWS][3, 2] == 1 and out[YIELDS_TO][4, 5] == 1


@given(seed=st.integers(0, 50), angle=st.floats(-np.pi, np.pi), dx=st.floats(-50, 50),
       dy=st.floats(-50, 50), mirror=st.booleans())
def test_invariant_to_rigid_motions_and_reflections(seed, angle, dx, dy, mirror):
    tracks, valid = random_scene(seed)
    ref = observed_pair_labels(tracks, valid, 5.0)
    got = observed_pair_labels(rigid(tracks, angle, np.array([dx, dy]), mirror), valid, 5.0)
    for k in ref:
        assert np.array_equal(got[k], ref[k]), k


@given(seed=st.integers(0, 50), perm_seed=st.integers(0, 2**16))
def test_equivariant_to_permutations(seed, perm_seed):
    tracks, valid = random_scene(seed)
    perm = np.random.default_rng(perm_seed).permutation(len(tracks))
    ref = observed_pair_labels(tracks, valid, 5.0)
    got = observed_pair_labels(tracks[perm], valid[perm], 5.0)
    for k in ref:
        assert np.array_equal(got[k], ref[k][np.ix_(perm, perm)]), k


@pytest.mark.parametrize("seed", range(4))
def test_structure_of_the_labels(seed):
    tracks, valid = random_scene(seed)
    out = observed_pair_labels(tracks, valid, 5.0)
    n = len(tracks)
    assert tuple(out) == tuple(PAIR_LABELS)
    g, f = out[SAME_GROUP], out[FOLLOWS]
    assert np.array_equal(g, g.T)
    assert not ((f == 1) & (f.T == 1)).any()
    for k, lab in out.items():
        assert lab.shape == (n, n) and (np.diag(lab) == -1).all()
        assert ((lab >= -1) & (lab < len(PAIR_LABELS[k]))).all()
    # each function alone agrees with the joint call
    for k, fn in ((SAME_GROUP, same_group), (FOLLOWS, follows), (YIELDS_TO, yields_to)):
        assert np.array_equal(fn(tracks, valid, 5.0), out[k])


# --------------------------------------------------------------------------- layout and errors


def test_labels_fit_the_store_layout(tmp_path):
    from stars.datasets.eth_ucy import GROUP_VOCAB
    from stars.store import Store, write_store

    assert PAIR_LABELS[SAME_GROUP] == GROUP_VOCAB == NO_YES  # the importer's same_group vocabulary
    info = DatasetInfo(name="t", pair_label_vocabs=PAIR_LABELS, rate=5.0, window_steps=40)
    scen = []
    for seed in range(3):
        tracks, valid = random_scene(seed)
        scen.append(Scenario(tau=np.r_[0, np.ones(len(tracks) - 1, int)], tracks=tracks, valid=valid,
                             pair_labels=observed_pair_labels(tracks, valid, 5.0), group=f"g{seed}",
                             rate=5.0).validate(info))
    path = write_store(tmp_path / "p.h5", info, iter(scen), splits=["train"] * len(scen))
    with Store(path) as s:
        for k, sc in enumerate(scen):
            assert s[k].equals(sc)


def test_bad_inputs_name_the_field():
    tracks, valid = build([walk(0, 0, 1, 0), walk(0, 1, 1, 0)], 5.0)
    with pytest.raises(RecordError, match=r"tracks: expected shape \[N, T, 3\]"):
        same_group(tracks[..., :2], valid, 5.0)
    with pytest.raises(RecordError, match="valid: expected shape"):
        follows(tracks, valid[:, 1:], 5.0)
    with pytest.raises(RecordError, match="rate"):
        yields_to(tracks, valid, 0.0)
    bad = tracks.copy()
    bad[1, 3, 0] = np.nan
    with pytest.raises(RecordError, match=r"tracks\[1, 3\]"):
        observed_pair_labels(bad, valid, 5.0)
    with pytest.raises(ValueError, match="group_min_share"):
        PairLabelParams(group_min_share=1.5)
    with pytest.raises(ValueError, match="follow_max_dist_m"):
        PairLabelParams(follow_max_dist_m=-1.0)


# --------------------------------------------------------------------------- real data


@pytest.mark.skipif(OPENTRAJ is None, reason=missing_data_message("opentraj_ethucy"))
def test_same_group_agrees_with_the_annotated_ethucy_groups():
    # OpenTraj's groups.txt (people walking together, annotated by hand) against the rule, over
    # the unordered pairs both label, one window every 8 s around the most central person of
    # the five annotated scenes. Measured: precision 0.745, recall 0.778 (docs/labels.md).
    from stars.datasets import eth_ucy as eu

    _, scen, _ = eu.load(OPENTRAJ, ego="central", stride=8.0, labels=False, max_windows=None, copy="opentraj")
    tp = fp = fn = pos = covered = 0
    for s in scen:
        ann, mine = s.pair_labels[SAME_GROUP], same_group(s.tracks, s.valid, s.rate)
        upper = np.triu(np.ones_like(ann, bool), 1)
        both = upper & (ann >= 0) & (mine >= 0)
        tp += (both & (ann == 1) & (mine == 1)).sum()
        fp += (both & (ann == 0) & (mine == 1)).sum()
        fn += (both & (ann == 1) & (mine == 0)).sum()
        pos += (upper & (ann == 1)).sum()
        covered += (upper & (ann == 1) & (mine >= 0)).sum()
    assert pos > 500
    assert covered / pos > 0.85  # the annotated pairs are mostly seen together >= 2 s
    assert tp / (tp + fp) > 0.65 and tp / (tp + fn) > 0.70
