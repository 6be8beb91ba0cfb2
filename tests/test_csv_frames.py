"""``stars import csv --frame robot``: a recording in a moving robot's frame (detections relative
to the robot, plus its odometry) comes out in one world frame; hand-computed cases."""

import math

import numpy as np
import pytest

from stars.cli import main
from stars.datasets.csv import load_csv
from stars.datasets.windows import WindowSpec
from stars.errors import UserError

R2 = 1 / math.sqrt(2)
# The robot drives along +x at 1 m/s while turning left at pi/4 rad/s: odometry at 1 Hz.
ODOMETRY = [(t, t, 0.0, t * math.pi / 4) for t in range(5)]
# A person standing at (2, 2) in the world, seen from the robot: R(-theta) (p - r), by hand.
STANDING = [(0, 2.0, 2.0), (1, 3 * R2, R2), (2, 2.0, 0.0), (3, 3 * R2, -R2), (4, 2.0, -2.0),
            # between odometry rows: robot at (0.5, 0) heading pi/8 (interpolated)
            (0.5, 1.5 * math.cos(math.pi / 8) + 2 * math.sin(math.pi / 8),
             -1.5 * math.sin(math.pi / 8) + 2 * math.cos(math.pi / 8))]
# A person walking +y at 1 m/s from (5, -2), seen from the robot.
WALKING = [(0, 5.0, -2.0), (1, 3 * R2, -5 * R2), (2, 0.0, -3.0), (3, -R2, -3 * R2), (4, -1.0, -2.0)]


def write(path, extra="", stand_heading=""):
    lines = ["group,time,agent,x,y,heading,type"]
    lines += [f"g,{t},robot,{x},{y},{h!r},robot" for t, x, y, h in ODOMETRY]
    lines += [f"g,{t},stand,{x!r},{y!r},{stand_heading},human" for t, x, y in STANDING]
    lines += [f"g,{t},walk,{x!r},{y!r},,human" for t, x, y in WALKING]
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


def test_moving_robot_frame_becomes_the_world_frame(tmp_path):
    _, windows, _ = load_csv(write(tmp_path / "ego.csv"), WindowSpec(duration=5, rate=1, stride=5), frame="robot")
    (w,) = list(windows)
    assert w.meta["agents"] == ["robot", "stand", "walk"] and w.valid.all()
    np.testing.assert_allclose(w.tracks[0, :, 0], [0, 1, 2, 3, 4], atol=1e-6)     # odometry as recorded
    np.testing.assert_allclose(w.tracks[1, :, :2], [[2.0, 2.0]] * 5, atol=1e-5)  # stands still in the world
    np.testing.assert_allclose(w.tracks[2, :, 0], 5.0, atol=1e-5)
    np.testing.assert_allclose(w.tracks[2, :, 1], [-2, -1, 0, 1, 2], atol=1e-5)
    np.testing.assert_allclose(w.tracks[2, :, 2], math.pi / 2, atol=1e-5)      # heading from world motion


def test_a_relative_heading_turns_with_the_robot(tmp_path):
    # the standing person always looks along the robot (relative heading 0)
    path = write(tmp_path / "ego.csv", stand_heading="0.0")
    _, windows, _ = load_csv(path, WindowSpec(duration=5, rate=1, stride=5), frame="robot")
    (w,) = list(windows)
    np.testing.assert_allclose(w.tracks[1, :, 2], [0, math.pi / 4, math.pi / 2, 3 * math.pi / 4, -math.pi],
                               atol=1e-5)


def test_a_detection_without_odometry_names_its_line(tmp_path):
    path = write(tmp_path / "ego.csv", "g,4.5,stand,1.0,1.0,,human\n")
    with pytest.raises(UserError, match=r"ego\.csv: line 18: --frame robot: no robot pose at time 4\.5"):
        list(load_csv(path, WindowSpec(duration=5, rate=1, stride=5), frame="robot")[1])


def test_a_group_needs_one_robot(tmp_path, capsys):
    path = write(tmp_path / "ego.csv", "h,0,a,1,1,,human\nh,1,a,1,1,,human\n")
    rc = main(["import", "csv", str(path), "--out", str(tmp_path / "o.h5"), "--window", "5", "--rate", "1",
               "--frame", "robot"])
    err = capsys.readouterr().err
    assert rc == 2 and "group 'h': --frame robot needs exactly one robot-type agent" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "o.h5").exists()


def test_cli_writes_the_world_tracks(tmp_path, capsys):
    from stars.store import Store

    rc = main(["import", "csv", str(write(tmp_path / "ego.csv")), "--out", str(tmp_path / "o.h5"),
               "--window", "5", "--rate", "1", "--frame", "robot"])
    assert rc == 0, capsys.readouterr().err
    with Store(tmp_path / "o.h5") as st:
        w = st[0]
        assert st.info.attrs["frame"] == "robot"
    np.testing.assert_allclose(w.tracks[1, :, :2], [[2.0, 2.0]] * 5, atol=1e-5)
