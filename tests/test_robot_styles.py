"""Robot style profiles: the style file and its errors, the draw, the policy's weave and planned
stop, each profile's effect on the robot label it targets (by the documented rules), and the
generator's --robot-style (own random stream, determinism, `family` = the old generator)."""

import numpy as np
import pytest

import sim.generate as gen
from scenarios.catalogue import load_family
from scenarios.robot_styles import (
    NEW_DIMENSIONS,
    STYLES_FILE,
    apply_robot_style,
    draw_robot_style,
    load_robot_styles,
    parse_robot_styles,
)
from sim.behaviours import CrowdBehaviour
from sim.windows import simulate_batch
from stars.cli import main
from stars.labels import RobotLabelParams, robot_labels, robot_metrics
from stars.store import Store
from stars.vocab import ROBOT_LABELS

RP = RobotLabelParams()

LONE = """
description = "a robot crossing an open room, one person standing far off"
[layout]
name = "open"
size = 20.0
[robot]
start = { rect = [-7.0, -7.0, 0.0, 0.0] }
goal = { rect = [7.0, 7.0, 0.0, 0.0] }
speed = [0.9, 0.9]
[[pedestrians]]
count = [1, 1]
start = { rect = [8.0, 9.0, 8.0, 9.0] }
goal = { rect = [8.0, 9.0, 8.5, 9.0] }
modes = { not_consider = 1.0 }
"""


@pytest.fixture(scope="module")
def lone(tmp_path_factory):
    p = tmp_path_factory.mktemp("fam") / "lone.toml"
    p.write_text(LONE)
    return load_family(p).sample(np.random.default_rng(0))


def rollout(spec, values):
    s = apply_robot_style(spec, values)
    ro = simulate_batch([s])[0]
    route = s.waypoints[0]
    return ro, robot_metrics(ro.tracks, ro.valid, 0, ro.rate, goal=route), robot_labels(
        ro.tracks, ro.valid, 0, ro.rate, goal=route)


# ----------------------------------------------------------------------------- the file

def test_builtin_profiles_load_with_positive_weights():
    styles = load_robot_styles()
    names = [s.name for s in styles]
    assert {"efficient", "cautious", "hesitant", "erratic", "detouring", "timid"} <= set(names)
    assert all(s.weight > 0 for s in styles) and all(s.description for s in styles)
    assert load_robot_styles(STYLES_FILE) == styles


@pytest.mark.parametrize("text, needle", [
    ("", "(top level): no profile"),
    ("[a]\nspeed = [0.5, 0.6]\n", "a.weight: missing"),
    ("[a]\nweight = -1\n", "a.weight: -1 outside"),
    ("[a]\nweight = 1\nsped = [0.5, 0.6]\n", "a.sped: unknown key"),
    ("[a]\nweight = 1\nspeed = [0.5, 0.6]\nspeed_scale = [1, 1]\n", "a.speed_scale: give speed"),
    ("[a]\nweight = 1\nweave = [10, 20]\n", "a.weave_period: missing (required with weave)"),
    ("[a]\nweight = 1\nweave_at = [1, 2]\n", "a.weave_at: given without weave"),
    ("[a]\nweight = 1\npause = [1, 2]\n", "a.pause_at: missing"),
    ("[a]\nweight = 1\nclearance = [1.0, 0.5]\n", "a.clearance: impossible range"),
    ("[a]\nweight = 1\nweave = [10, 120]\nweave_period = 5\n", "a.weave: 120 outside"),
    ("[a]\nweight = 1\nhesitation = \"lots\"\n", "a.hesitation: expected [min, max]"),
    ("[a]\nweight = 0\n[b]\nweight = 0\n", "weight: every profile has weight 0"),
    ("[a]\nweight = 1\ndescription = 3\n", "a.description: expected a string"),
    ("a = 1\n", "a: expected a table"),
    ("[a\n", "not valid TOML"),
])
def test_bad_style_files_give_one_line_errors(tmp_path, capsys, text, needle):
    p = tmp_path / "styles.toml"
    p.write_text(text)
    rc = main(["generate", "--out", str(tmp_path / "s.h5"), "--count", "2", "--no-progress",
               "--robot-style", str(p)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and needle in err and str(p) in err and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "s.h5").exists()


def test_unknown_robot_style_value_is_refused(tmp_path, capsys):
    rc = main(["generate", "--out", str(tmp_path / "s.h5"), "--count", "2", "--robot-style", "wild"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--robot-style" in err and "'wild'" in err and "\n" not in err


# ----------------------------------------------------------------------------- the draw

def test_draw_follows_the_weights_and_ranges():
    styles = parse_robot_styles({"a": {"weight": 3.0, "speed": [0.4, 0.5]},
                                 "b": {"weight": 1.0, "pause": [1.0, 2.0], "pause_at": [0.0, 3.0]},
                                 "c": {"weight": 0.0}}, "x.toml")
    rng = np.random.default_rng(7)
    draws = [draw_robot_style(styles, rng) for _ in range(4000)]
    names = [n for n, _ in draws]
    share_a = names.count("a") / len(names)
    assert "c" not in names and abs(share_a - 0.75) < 5 * np.sqrt(0.75 * 0.25 / len(names))
    for n, v in draws:
        if n == "a":
            assert set(v) == {"speed"} and 0.4 <= v["speed"] <= 0.5
        else:
            assert set(v) == {"pause", "pause_at"} and 1.0 <= v["pause"] <= 2.0 and 0.0 <= v["pause_at"] <= 3.0


def test_draw_does_not_depend_on_the_order_of_keys_in_the_file():
    a = parse_robot_styles({"p": {"weight": 1, "jerkiness": [0, 0.3], "speed": [0.3, 0.9]}}, "a")
    b = parse_robot_styles({"p": {"speed": [0.3, 0.9], "jerkiness": [0, 0.3], "weight": 1}}, "b")
    assert draw_robot_style(a, np.random.default_rng(3)) == draw_robot_style(b, np.random.default_rng(3))


def test_apply_replaces_or_scales_the_speed_and_keeps_everything_else(lone):
    s = apply_robot_style(lone, {"speed": 0.4, "weave": 60.0, "weave_period": 5.0})
    assert s.speed[0] == 0.4 and s.max_speed[0] == pytest.approx(0.48)
    assert np.array_equal(s.speed[1:], lone.speed[1:]) and np.array_equal(s.pos, lone.pos)
    assert np.array_equal(s.modes, lone.modes) and s.noise_seed == lone.noise_seed
    assert s.style["weave"] == 60.0 and s.style["pause"] == 0.0 and set(NEW_DIMENSIONS) <= set(s.style)
    assert s.style["clearance"] == lone.style["clearance"]  # silent keys keep the family's
    assert lone.speed[0] == 0.9 and "weave" not in lone.style  # the original is untouched
    t = apply_robot_style(lone, {"speed_scale": 0.5})
    assert t.speed[0] == pytest.approx(0.45) and t.max_speed[0] == pytest.approx(1.2 * 0.45)


# ----------------------------------------------------------------------------- the policy

def _command(spec, t):
    """The robot's first command at episode time ``t`` (no noise, no hesitation draw)."""
    beh = CrowdBehaviour(spec, dt=0.1)
    beh.t = t
    n = spec.num_agents
    v = beh.act(spec.pos[None], np.zeros((1, n, 2)), np.zeros((1, n)), spec.waypoints[:, 0][None],
                np.ones((1, n), bool), np.zeros((1, n, 2)), np.full((1, n), 0.999))
    return v[0, 0]


def test_weave_turns_the_planned_heading_by_the_hand_computed_angle(lone):
    # goal straight along +x, nobody and no wall within reach: the command is the planned
    # heading at the preferred speed, weave * sin(2 pi (t - weave_at) / period) off the goal bearing
    s = apply_robot_style(lone, {"weave": 60.0, "weave_period": 4.0, "weave_at": 2.0})
    for t, deg in ((1.0, 0.0), (2.0, 0.0), (3.0, 60.0), (4.0, 0.0), (5.0, -60.0), (2.5, 60 * np.sin(np.pi / 4))):
        v = _command(s, t)
        assert np.degrees(np.arctan2(v[1], v[0])) == pytest.approx(deg, abs=1e-6)
        assert np.hypot(*v) == pytest.approx(0.9)


def test_planned_stop_commands_zero_only_during_the_pause(lone):
    s = apply_robot_style(lone, {"pause": 2.0, "pause_at": 3.0})
    assert np.hypot(*_command(s, 2.9)) == pytest.approx(0.9)
    assert np.hypot(*_command(s, 3.0)) == 0.0 and np.hypot(*_command(s, 4.9)) == 0.0
    assert np.hypot(*_command(s, 5.0)) == pytest.approx(0.9)


# ----------------------------------------------------------------------------- profiles vs label rules

def test_efficient_robot_is_competent_unsurprising_and_legible(lone):
    _, m, lab = rollout(lone, {"clearance": 0.4, "hesitation": 0.0, "jerkiness": 0.0})
    assert m["goal_directness"] >= RP.intention_min_directness and m["stops"] == 0
    assert m["max_yaw_rate"] <= RP.surprise_max_yaw_rate
    assert lab == {"competence": 1, "surprise": 0, "intention": 1}


def test_detouring_robot_loses_directness_so_intention_and_competence(lone):
    _, m, lab = rollout(lone, {"weave": 80.0, "weave_period": 5.5, "weave_at": 2.5})
    assert m["goal_directness"] < RP.intention_min_directness  # documented intention rule
    assert m["goal_directness"] < RP.competence_min_efficiency  # and competence's efficiency
    assert lab["intention"] == 0 and lab["competence"] == 0


def test_planned_stop_is_a_stop_and_go_for_surprise(lone):
    ro, m, lab = rollout(lone, {"pause": 3.0, "pause_at": 2.0})
    speed = np.hypot(*np.diff(ro.tracks[0, :, :2], axis=0).T) * ro.rate
    t = (np.arange(len(speed)) + 0.5) / ro.rate
    assert (speed[(t > 3.0) & (t < 4.8)] < RP.stop_speed).all()  # standing (after braking)
    assert (speed[(t > 1.0) & (t < 2.0)] > RP.move_speed).all() and (speed[t > 6.5] > RP.move_speed).all()
    assert m["stops"] >= RP.surprise_min_stops and lab["surprise"] == 1
    assert lab["intention"] == 1  # a pause does not make the path indirect


def test_hesitant_robot_stops_and_goes(lone):
    _, m, lab = rollout(lone, {"hesitation": 0.6})
    assert m["stops"] >= RP.surprise_min_stops and lab["surprise"] == 1 and lab["intention"] == 1


def test_erratic_robot_turns_sharply(lone):
    _, m, lab = rollout(lone, {"jerkiness": 0.2})
    assert m["max_yaw_rate"] > RP.surprise_max_yaw_rate and lab["surprise"] == 1


def test_cautious_robot_progresses_slower_than_an_efficient_one(lone):
    # alone, 0.3-0.38 m/s still counts as progressing (>= 0.3 m/s); near people its wide berth
    # slows it further, which is how the profile lowers competence (docs/simulator.md)
    _, m_fast, _ = rollout(lone, {})
    _, m, lab = rollout(lone, {"speed": 0.34, "clearance": 1.0})
    dur = m["duration"]
    assert m["goal_progress"] / dur < 0.4 < m_fast["goal_progress"] / dur
    assert lab["intention"] == 1  # slow, but straight at its goal


# ----------------------------------------------------------------------------- the generator

def _windows(path):
    with Store(path) as st:
        return [st[i] for i in range(len(st))]


def test_varied_styles_keep_every_other_draw_and_family_is_the_old_generator(tmp_path):
    kw = dict(count=16, seed=3, progress=False)
    fam = gen.generate_store(gen.GenerateConfig(out=tmp_path / "f.h5", robot_style="family", **kw)).path
    var = gen.generate_store(gen.GenerateConfig(out=tmp_path / "v.h5", **kw)).path
    wf, wv = _windows(fam), _windows(var)
    with Store(fam) as a, Store(var) as b:
        assert "robot_style" not in a.info.attrs and b.info.attrs["robot_style"] == "varied"
    names = {s.name for s in load_robot_styles()}
    for a, b in zip(wf, wv, strict=True):
        # the style comes from its own stream: family, focus, pedestrians' starts and modes stay
        assert a.group == b.group and a.meta["focus"] == b.meta["focus"]
        assert a.meta["assigned"] == b.meta["assigned"]
        assert np.array_equal(a.tracks[1:, 0], b.tracks[1:, 0]) and np.array_equal(a.tracks[0, 0], b.tracks[0, 0])
        assert "robot_style" not in a.meta and b.meta["robot_style"] in names
        assert set(NEW_DIMENSIONS) <= set(b.meta["style"])
    assert len({w.meta["robot_style"] for w in wv}) >= 3


def test_varied_styles_are_deterministic_across_runs_and_workers(tmp_path):
    kw = dict(count=8, seed=11, progress=False)
    a = gen.generate_store(gen.GenerateConfig(out=tmp_path / "a.h5", **kw)).path
    b = gen.generate_store(gen.GenerateConfig(out=tmp_path / "b.h5", **kw)).path
    c = gen.generate_store(gen.GenerateConfig(out=tmp_path / "c.h5", workers=2, **kw)).path
    assert a.read_bytes() == b.read_bytes() == c.read_bytes()
    # a style file of one profile: every window takes it
    p = tmp_path / "one.toml"
    p.write_text('[stopper]\nweight = 1\npause = [2.0, 2.0]\npause_at = [1.5, 1.5]\n')
    d = gen.generate_store(gen.GenerateConfig(out=tmp_path / "d.h5", robot_style=str(p), **kw)).path
    wd = _windows(d)
    assert all(w.meta["robot_style"] == "stopper" and w.meta["style"]["pause"] == 2.0 for w in wd)


def test_default_mix_gives_every_robot_label_a_sizeable_minority(tmp_path):
    # the target (>= 25%, measured on 400 windows: docs/labels.md) with a robust margin on 120
    p = gen.generate_store(gen.GenerateConfig(out=tmp_path / "s.h5", count=120, seed=0, progress=False)).path
    with Store(p) as st:
        for k in ROBOT_LABELS:
            high = float(st.graph_label_array(k).mean())
            assert min(high, 1 - high) >= 0.15, (k, high)
