"""The scenario catalogue: loading, validation errors naming file and key, the CLI listing."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from scenarios.catalogue import FAMILIES_DIR, load_catalogue, load_family, select
from stars.cli import main
from stars.errors import UserError
from stars.vocab import ACTIONS

GOOD = """
description = "test family"
[layout]
name = "corridor"
width = 3.0
length = 20.0
[robot]
start = { rect = [-6.0, -5.0, -0.2, 0.2] }
goal = { rect = [6.0, 7.0, -0.2, 0.2] }
[[pedestrians]]
count = [1, 2]
start = { rect = [3.0, 4.0, -0.5, 0.5] }
goal = { rect = [-8.0, -7.0, -0.5, 0.5] }
modes = { avoid = 1.0, yield = 1.0 }
"""


def write(tmp_path, text, name="fam.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_catalogue_has_the_francis_families():
    cat = load_catalogue()
    assert len(cat) >= 10
    for name in ("frontal_approach", "pedestrian_overtaking", "robot_overtaking", "intersection",
                 "blind_corner", "narrow_doorway", "following_leading", "parallel_traffic",
                 "perpendicular_traffic", "circular_crossing", "crowd_navigation", "robot_crowding"):
        assert name in cat
    # every intent is expressible somewhere
    assert set().union(*(f.modes for f in cat.values())) == set(ACTIONS)


def test_user_family_file_loads_and_samples(tmp_path):
    fam = load_family(write(tmp_path, GOOD))
    assert fam.name == "fam" and fam.layout.name == "corridor"
    spec = fam.sample(np.random.default_rng(0))
    assert spec.pos.shape[0] in (2, 3)
    # starts are inside the drawn regions
    assert -6.0 <= spec.pos[0, 0] <= -5.0 and (spec.pos[1:, 0] >= 3.0).all() and (spec.pos[1:, 0] <= 4.0).all()
    assert set(spec.modes[1:].tolist()) <= {ACTIONS.index("avoid"), ACTIONS.index("yield")}
    cat = load_catalogue([tmp_path])
    assert list(cat) == ["fam"]


@pytest.mark.parametrize("edit, key", [
    (lambda s: s.replace('description = "test family"', 'descripton = "x"'), "descripton"),
    (lambda s: s.replace("count = [1, 2]", "count = [3, 1]"), "pedestrians[0].count"),
    (lambda s: s.replace("count = [1, 2]", "count = [1, 2]\nsped = [1, 2]"), "pedestrians[0].sped"),
    (lambda s: s.replace('name = "corridor"', 'name = "maze"'), "layout.name"),
    (lambda s: s.replace("width = 3.0", "width = 2.0"), "pedestrians[0].modes.avoid"),
    (lambda s: s.replace("avoid = 1.0", "dance = 1.0"), "pedestrians[0].modes.dance"),
    (lambda s: s.replace("avoid = 1.0, yield = 1.0", "follow = 1.0"), "pedestrians[0].modes.follow"),
    (lambda s: s.replace("[-8.0, -7.0, -0.5, 0.5]", "[-8.0, -7.0, -5.0, 5.0]"), "pedestrians[0].goal"),
    (lambda s: s.replace("[robot]", "[robot]\nspeed = [0.5, 9.0]"), "robot.speed"),
    (lambda s: s + "\n[window]\nrate = 3.0\n", "window.rate"),
])
def test_bad_files_name_file_and_key(tmp_path, edit, key):
    p = write(tmp_path, edit(GOOD))
    with pytest.raises(UserError) as e:
        load_family(p)
    msg = str(e.value)
    assert str(p) in msg and key in msg, msg


def test_not_toml_and_missing(tmp_path):
    with pytest.raises(UserError, match="not valid TOML"):
        load_family(write(tmp_path, "a = [1,"))
    with pytest.raises(UserError, match="no such"):
        load_catalogue([tmp_path / "nope"])
    with pytest.raises(UserError, match="unknown family"):
        select(load_catalogue(), "frontal_approach,nope")


def test_duplicate_family_names(tmp_path):
    write(tmp_path, GOOD, "a.toml")
    write(tmp_path, 'name = "a"\n' + GOOD, "b.toml")
    with pytest.raises(UserError, match="already defined"):
        load_catalogue([tmp_path])


def test_cli_lists_one_line_per_family(capsys, tmp_path):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    n = len(load_catalogue())
    assert len(out) == n + 2  # header, families, count
    assert out[-1] == f"{n} families"
    bad = write(tmp_path, GOOD.replace("count = [1, 2]", "count = [2, 1]"))
    r = subprocess.run([sys.executable, "-m", "stars.cli", "scenarios", "--scenarios-dir", str(bad)],
                       capture_output=True, text=True, cwd=Path(__file__).parents[1])
    assert r.returncode == 2
    assert "count" in r.stderr and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_builtin_files_are_shipped():
    assert len(list(FAMILIES_DIR.glob("*.toml"))) >= 10


def test_undecodable_and_deeply_nested_toml_are_one_line(tmp_path):
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes(b'name = "x"\ndescription = "caf\xe9"\n')
    with pytest.raises(UserError, match=r"latin1\.toml: not UTF-8 text \(byte 0xe9 on line 2\)"):
        load_family(latin1)
    for name, text in (("arrays", "x = " + "[" * 5000 + "]" * 5000), ("tables", "x = " + "{a = " * 3000 + "1" + "}" * 3000)):
        deep = tmp_path / f"{name}.toml"
        deep.write_text(text + "\n")
        with pytest.raises(UserError, match=rf"{name}\.toml: not valid TOML \(arrays or tables nested too deeply\)"):
            load_catalogue([deep])
    folder = tmp_path / "x.toml"
    folder.mkdir()
    with pytest.raises(UserError, match="x.toml: is a folder"):
        load_family(folder)


def test_select_refuses_an_empty_list_of_names():
    cat = load_catalogue()
    for names in (",", " , ,", []):
        with pytest.raises(UserError, match="--scenarios: no family named"):
            select(cat, names)
    first = next(iter(cat))
    assert [f.name for f in select(cat, f" {first} ,")] == [first]
    assert len(select(cat, None)) == len(cat) == len(select(cat, "all"))


def test_a_forced_total_is_met_by_every_built_in_family():
    """``num_pedestrians`` fixes the crowd size (CrowdEnv and the vector env rely on it), also
    where a 'near' group finds fewer partners than it was given (crowd_parting's stepping-out
    rows, which only a yielding front pedestrian has): the rest walk in the next group."""
    for name, fam in load_catalogue().items():
        for n in (1, 4, 7, 8, 12, 16):
            rng = np.random.default_rng(n)
            for _ in range(12):
                assert fam.sample(rng, num_pedestrians=n).num_agents == n + 1, (name, n)
