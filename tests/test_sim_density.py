"""Start-density cap of the scenario families: over-dense groups are refused on load, and a
family at the cap keeps every agent apart at the start and inside its walls."""

import math
import tomllib

import numpy as np
import pytest

from scenarios.catalogue import (
    FAMILIES_DIR,
    MAX_START_DENSITY,
    Region,
    load_catalogue,
    load_family,
    parse_family,
    start_area,
    start_density,
)
from sim.generate import sample_episode, simulate_batch
from stars.cli import main
from stars.errors import UserError

BASE = tomllib.loads((FAMILIES_DIR / "frontal_approach.toml").read_text())


def _toml(count, start):
    group = dict(BASE["pedestrians"][0], count=count, start=start)
    return dict(BASE, pedestrians=[group])


def _write(path, data):
    lines = [f"description = {data['description']!r}".replace("'", '"'), "[layout]", 'name = "corridor"',
             f"length = {data['layout']['length']}", f"width = {data['layout']['width']}", "[robot]",
             "start = { rect = [-7.0, -6.0, -0.3, 0.3] }", "goal = { rect = [10.0, 11.0, -0.3, 0.3] }",
             "[[pedestrians]]", f"count = {list(data['pedestrians'][0]['count'])}",
             f"start = {{ rect = {data['pedestrians'][0]['start']['rect']} }}",
             "goal = { rect = [-11.0, -10.0, -0.8, 0.8] }", "modes = { not_consider = 1.0 }"]
    path.write_text("\n".join(lines) + "\n")


def test_areas_of_start_regions():
    assert start_area(Region("rect", (3.0, 6.0, -0.8, 0.8))) == pytest.approx(4.8)
    assert start_area(Region("robot_relative", (-3.0, -1.0, -0.5, 0.5))) == pytest.approx(2.0)
    ring = Region("ring", (3.5, 4.5), (0.0, 0.0), (-90.0, 90.0))  # half an annulus
    assert start_area(ring) == pytest.approx(0.5 * math.pi * (4.5**2 - 3.5**2))
    assert start_area(Region("antipode")) is None


def test_200_pedestrians_in_a_small_box_are_refused(tmp_path, capsys):
    """The reported case: 200 pedestrians in a 4.8 m^2 start box."""
    with pytest.raises(UserError, match=r"pedestrians\[0\]\.count: up to 200 pedestrians .* \(41\.46 per m\^2 beyond"):
        parse_family(_toml([200, 200], {"rect": [3.0, 6.0, -0.8, 0.8]}), "dense.toml", "dense")
    _write(tmp_path / "dense.toml", _toml([200, 200], {"rect": [3.0, 6.0, -0.8, 0.8]}))
    rc = main(["scenarios", "--scenarios-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and "dense.toml" in err and "per m^2" in err and "Traceback" not in err
    with pytest.raises(UserError, match="no area"):  # two people on one point
        parse_family(_toml([2, 2], {"rect": [3.0, 3.0, 0.0, 0.0]}), "point.toml", "point")


def test_the_cap_is_inclusive_and_single_pedestrians_are_exempt():
    rect = [3.0, 6.0, -0.8, 0.8]  # 4.8 m^2
    most = int(MAX_START_DENSITY * 4.8) + 1  # the first pedestrian needs no room of its own
    assert start_density(most, Region("rect", tuple(rect))) <= MAX_START_DENSITY
    parse_family(_toml([1, most], {"rect": rect}), "ok.toml", "ok")
    with pytest.raises(UserError, match="per m"):
        parse_family(_toml([1, most + 1], {"rect": rect}), "over.toml", "over")
    parse_family(_toml([1, 1], {"rect": [3.0, 3.0, 0.0, 0.0]}), "one.toml", "one")  # a point start is fine for one


def test_every_built_in_family_is_within_the_cap():
    for fam in load_catalogue().values():
        for g in fam.groups:
            dens = start_density(g.count[1], g.start)
            assert dens is None or dens <= MAX_START_DENSITY, (fam.name, g.name)


def test_a_family_at_the_cap_keeps_agents_apart_and_inside(tmp_path):
    rect = [2.0, 8.0, -1.4, 1.4]  # 16.8 m^2 in a 3.2 m corridor, packed with oncoming people
    most = int(MAX_START_DENSITY * 16.8) + 1
    _write(tmp_path / "cap.toml", _toml([most, most], {"rect": rect}))
    fam = load_family(tmp_path / "cap.toml")
    ros = simulate_batch([sample_episode(fam, np.random.default_rng(s)) for s in range(6)])
    for ro in ros:
        start, r = ro.tracks[:, 0, :2], ro.spec.radius
        gap = np.linalg.norm(start[:, None] - start[None], axis=-1) - r[:, None] - r[None]
        np.fill_diagonal(gap, np.inf)
        assert gap.min() > 0.0  # nobody starts overlapped
        pts = ro.tracks[..., :2][ro.valid]
        assert fam.layout.inside(pts, margin=-0.05).all()  # nobody pushed through a wall
