"""The family file's schema: every key of a scenario family TOML checked, with its error message.

``parse_family(data, where)`` validates a parsed document key by key (in the order of
docs/simulator.md, "The scenario catalogue") and builds the :class:`scenarios.family.Family`;
each failure is one :class:`stars.errors.UserError` naming the file and key. Also the shared
checks (``_number``, ``_range``, ``_check_keys``, ``check_rate``, ``read_toml``, which
``scenarios.robot_styles`` reuses) and the start-density limit.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from scenarios.family import Family
from scenarios.layouts import LATERAL_MODES, LAYOUT_PARAMS, LAYOUTS, Layout
from scenarios.spec import LINKS, PHYSICS_RATE, GroupSpec, Region, RobotSpec
from stars.errors import UserError
from stars.vocab import ACTIONS

SAME_DIRECTION_MODES = ("follow", "overtake")
"""Modes that need the pedestrian to travel the robot's way, starting behind it."""
MAX_START_DENSITY = 1.0
"""Most pedestrians per square metre a group's start region may hold, counting those beyond
the first (``(count_max - 1) / area``: one pedestrian needs no room, each further one 1 m^2).
At this density the sampler still places everyone apart and contacts stay within centimetres;
denser starts begin overlapped (tens of centimetres) and a packed box pushes bodies through
walls (measured in docs/simulator.md)."""

_TOP_KEYS = {"name", "description", "reference", "layout", "window", "robot", "pedestrians", "weight",
             "robot_styles"}
_WINDOW_KEYS = {"length", "rate"}
_ROBOT_KEYS = {"start", "goal", "via", "speed", "clearance", "hesitation", "jerkiness"}
_GROUP_KEYS = {"count", "start", "goal", "via", "speed", "delay", "modes", "focus", "name",
               "leader", "link", "pause", "yield_to_pedestrian", "same_count", "present",
               "unseen_by_robot", "overtake_lane", "noise"}
_REGION_KINDS = {"rect", "ring", "robot_relative", "antipode", "offset", "near"}


def _fail(where: str, key: str, msg: str):
    raise UserError(f"{where}: {key}: {msg}")


def _number(where, key, v, lo=-math.inf, hi=math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        _fail(where, key, f"expected a finite number, got {v!r}")
    if not lo <= v <= hi:
        _fail(where, key, f"{v} outside the allowed range [{lo}, {hi}]")
    return float(v)


def _range(where, key, v, lo=-math.inf, hi=math.inf, integer=False) -> tuple[float, float]:
    """A ``[min, max]`` pair (or a single number meaning ``[v, v]``) within ``[lo, hi]``."""
    if isinstance(v, int | float) and not isinstance(v, bool):
        v = [v, v]
    if not isinstance(v, list) or len(v) != 2:
        _fail(where, key, f"expected [min, max], got {v!r}")
    a = _number(where, key, v[0], lo, hi)
    b = _number(where, key, v[1], lo, hi)
    if a > b:
        _fail(where, key, f"impossible range: min {a} > max {b}")
    if integer and (a != int(a) or b != int(b)):
        _fail(where, key, f"expected whole numbers, got {v!r}")
    return a, b


def _check_keys(where: str, prefix: str, d, allowed: set[str]):
    if not isinstance(d, dict):
        _fail(where, prefix, f"expected a table, got {type(d).__name__}")
    unknown = sorted(set(d) - allowed)
    if unknown:
        _fail(where, f"{prefix}.{unknown[0]}" if prefix else unknown[0],
              f"unknown key (allowed: {', '.join(sorted(allowed))})")


def _region(where, key, d, goal: bool) -> Region:
    if not isinstance(d, dict) or len(d) == 0:
        _fail(where, key, "expected a table such as { rect = [x0, x1, y0, y1] }")
    kinds = set(d) & _REGION_KINDS
    extra = set(d) - _REGION_KINDS - {"center", "angles", "by", "only"}
    if extra:
        _fail(where, f"{key}.{sorted(extra)[0]}",
              f"unknown key (allowed: {', '.join(sorted(_REGION_KINDS | {'center', 'angles', 'by', 'only'}))})")
    if len(kinds) != 1:
        _fail(where, key, f"give exactly one of {sorted(_REGION_KINDS)}, got {sorted(kinds)}")
    kind = kinds.pop()
    if kind in ("antipode", "offset") and not goal:
        _fail(where, f"{key}.{kind}", "only a goal can be placed relative to its start")
    for part in ("by", "only"):
        if part in d and kind != "near":
            _fail(where, f"{key}.{part}", "only a near start has it")
    if kind == "near":
        if goal:
            _fail(where, f"{key}.near", "only a start can be placed by another group's pedestrians")
        if not isinstance(d["near"], str) or not d["near"]:
            _fail(where, f"{key}.near", f"expected a group's name, got {d['near']!r}")
        if "by" not in d:
            _fail(where, f"{key}.by", "missing (a near start needs by = [a0, a1, l0, l1])")
        by = d["by"]
        if not isinstance(by, list) or len(by) != 4:
            _fail(where, f"{key}.by", f"expected [a0, a1, l0, l1], got {by!r}")
        only = d.get("only", "")
        if "only" in d and only not in ACTIONS:
            _fail(where, f"{key}.only", f"expected one of {', '.join(ACTIONS)}, got {only!r}")
        return Region("near", _range(where, f"{key}.by", by[:2]) + _range(where, f"{key}.by", by[2:]),
                      group=d["near"], only=only)
    center = (0.0, 0.0)
    if "center" in d:
        c = d["center"]
        if not isinstance(c, list) or len(c) != 2:
            _fail(where, f"{key}.center", f"expected [x, y], got {c!r}")
        center = (_number(where, f"{key}.center", c[0]), _number(where, f"{key}.center", c[1]))
    v = d[kind]
    if kind == "antipode":
        if v is not True:
            _fail(where, f"{key}.antipode", "expected true")
        return Region(kind, (), center)
    if "angles" in d and kind != "ring":
        _fail(where, f"{key}.angles", "only a ring has angles")
    if kind == "ring":
        r = _range(where, f"{key}.ring", v, 0.0)
        ang = _range(where, f"{key}.angles", d.get("angles", [-180.0, 180.0]), -360.0, 360.0)
        return Region(kind, r, center, ang)
    if not isinstance(v, list) or len(v) != 4:
        _fail(where, f"{key}.{kind}", f"expected [x0, x1, y0, y1], got {v!r}")
    a = _range(where, f"{key}.{kind}", v[:2])
    b = _range(where, f"{key}.{kind}", v[2:])
    return Region(kind, a + b, center)


def _via(where, key, v) -> tuple[tuple[float, float], ...]:
    if not isinstance(v, list) or any(not isinstance(p, list) or len(p) != 2 for p in v):
        _fail(where, key, f"expected a list of [x, y] points, got {v!r}")
    return tuple((_number(where, key, p[0]), _number(where, key, p[1])) for p in v)


def _parse_group(where, i, g, layout: Layout, r_start, r_dir) -> GroupSpec:
    key = f"pedestrians[{i}]"
    _check_keys(where, key, g, _GROUP_KEYS)
    led = g.get("leader", "")
    if not isinstance(led, str):
        _fail(where, f"{key}.leader", f"expected \"first\" or a group's name, got {led!r}")
    same = g.get("same_count", "")
    if not isinstance(same, str) or ("same_count" in g and not same):
        _fail(where, f"{key}.same_count", f"expected a group's name, got {same!r}")
    if same and "count" in g:
        _fail(where, f"{key}.count", "give count or same_count, not both")
    if "start" in g:
        start = _region(where, f"{key}.start", g["start"], goal=False)
    near = "start" in g and start.kind == "near"
    if near and (same or "count" in g):
        _fail(where, f"{key}.{'same_count' if same else 'count'}",
              "a group that starts near another has one pedestrian by each of its pedestrians; leave it out")
    for req in ("count", "start", "goal") + (() if led not in ("", "first") else ("modes",)):
        if req not in g and not (req == "count" and (same or near)):
            _fail(where, f"{key}.{req}", "missing")
    count = (0, 0) if same or near else _range(where, f"{key}.count", g["count"], 0, 200, integer=True)
    goal = _region(where, f"{key}.goal", g["goal"], goal=True)
    modes = g.get("modes", {"not_consider": 1.0})
    if led not in ("", "first") and modes != {"not_consider": 1.0}:
        _fail(where, f"{key}.modes", f"a group led by {led!r} takes its leaders' labels; "
              "leave modes out (its pedestrians ignore the robot)")
    _check_keys(where, f"{key}.modes", modes, set(ACTIONS))
    weights = {m: _number(where, f"{key}.modes.{m}", w, 0.0) for m, w in modes.items()}
    if sum(weights.values()) <= 0:
        _fail(where, f"{key}.modes", "needs at least one mode with a positive weight")
    for m, w in weights.items():
        if w > 0 and m not in layout.modes:
            _fail(where, f"{key}.modes.{m}",
                  f"layout {layout.name!r} cannot express {m!r} (narrowest passage "
                  f"{layout.min_width} m; {', '.join(LATERAL_MODES)} need >= 2.4 m)")
    s_c = start.centre(robot_start=r_start, robot_dir=r_dir)
    g_c = goal.centre(start_centre=s_c, robot_start=r_start, robot_dir=r_dir)
    for m in SAME_DIRECTION_MODES:
        if weights.get(m, 0) <= 0:
            continue
        if s_c is None or g_c is None:
            _fail(where, f"{key}.modes.{m}", f"{m!r} needs start and goal regions with a fixed "
                  "place (rect, robot_relative or offset), travelling the robot's way")
        travel = g_c - s_c
        if travel @ r_dir < 0.7 * np.linalg.norm(travel):
            _fail(where, f"{key}.modes.{m}", f"{m!r} needs the group to travel the robot's way "
                  f"(group direction {np.round(travel, 2).tolist()}, robot {np.round(r_dir, 2).tolist()})")
        if (s_c - r_start) @ r_dir > 0:
            _fail(where, f"{key}.modes.{m}", f"{m!r} needs the group to start behind the robot")
    via = _via(where, f"{key}.via", g.get("via", []))
    speed = _range(where, f"{key}.speed", g.get("speed", [1.1, 1.4]), 0.05, 2.5)
    delay = _range(where, f"{key}.delay", g.get("delay", [0.0, 0.0]), 0.0, 3600.0)
    focus = g.get("focus", True)
    if not isinstance(focus, bool):
        _fail(where, f"{key}.focus", f"expected true or false, got {focus!r}")
    if led not in ("", "first"):
        if g.get("focus", False):
            _fail(where, f"{key}.focus", f"a group led by {led!r} takes its leaders' labels, not the focus")
        focus = False
    link = g.get("link", "beside")
    if link not in LINKS:
        _fail(where, f"{key}.link", f"expected one of {', '.join(LINKS)}, got {link!r}")
    if "link" in g and not led:
        _fail(where, f"{key}.link", "a link needs a leader (leader = \"first\" or a group's name)")
    pause = None
    if "pause" in g:
        pz = g["pause"]
        _check_keys(where, f"{key}.pause", pz, {"chance", "at", "seconds"})
        for req in ("chance", "seconds"):
            if req not in pz:
                _fail(where, f"{key}.pause.{req}", "missing")
        at = _range(where, f"{key}.pause.at", pz.get("at", [0.0, 0.0]), 0.0, 600.0)
        sec = _range(where, f"{key}.pause.seconds", pz["seconds"], 0.1, 600.0)
        pause = (_number(where, f"{key}.pause.chance", pz["chance"], 0.0, 1.0), *at, *sec)
    ytp = None
    if "yield_to_pedestrian" in g:
        yt = g["yield_to_pedestrian"]
        _check_keys(where, f"{key}.yield_to_pedestrian", yt, {"group", "share"})
        if not isinstance(yt.get("group"), str):
            _fail(where, f"{key}.yield_to_pedestrian.group", "expected a group's name")
        ytp = (yt["group"], _number(where, f"{key}.yield_to_pedestrian.share", yt.get("share", 1.0), 0.0, 1.0))
    present = _number(where, f"{key}.present", g.get("present", 1.0), 0.0, 1.0)
    unseen = g.get("unseen_by_robot", False)
    if not isinstance(unseen, bool):
        _fail(where, f"{key}.unseen_by_robot", f"expected true or false, got {unseen!r}")
    noise = _number(where, f"{key}.noise", g.get("noise", 1.0), 0.0, 10.0)
    lane = None
    if "overtake_lane" in g:
        lane = _number(where, f"{key}.overtake_lane", g["overtake_lane"], 0.6, 5.0)
        if weights.get("overtake", 0) <= 0:
            _fail(where, f"{key}.overtake_lane", "only a group that may overtake has a passing lane")
    if not (same or near):  # a same_count group is checked once its count is known (_check_context)
        _check_density(where, key, count[1], start)
    for part, reg in (("start", start), ("goal", goal)):
        pts = reg.corners(robot_start=r_start, robot_dir=r_dir)
        if len(pts) and not layout.inside(pts).all():
            bad = pts[~layout.inside(pts)][0]
            _fail(where, f"{key}.{part}", f"region reaches outside the {layout.name!r} layout's free "
                  f"space (point {np.round(bad, 2).tolist()})")
    return GroupSpec(count=(int(count[0]), int(count[1])), start=start, goal=goal, modes=weights,
                     via=via, speed=speed, delay=delay, focus=focus, name=str(g.get("name", "")),
                     leader=led, link=link, pause=pause, yield_to_pedestrian=ytp, same_count=same,
                     present=present, unseen_by_robot=unseen, overtake_lane=lane,
                     noise=noise)


def _check_context(where: str, groups: tuple[GroupSpec, ...]) -> tuple[GroupSpec, ...]:
    """Leaders, yield targets and same_count name existing groups, once each; chains of leaders
    end. Returns the groups with each same_count group's count range set to its model's."""
    names = [g.name for g in groups]
    for i, g in enumerate(groups):
        for what, ref in (("leader", g.leader), ("yield_to_pedestrian.group",
                                                 g.yield_to_pedestrian[0] if g.yield_to_pedestrian else ""),
                          ("same_count", g.same_count), ("start.near", g.start.group)):
            if not ref or (what == "leader" and ref == "first"):
                continue
            if names.count(ref) != 1:
                _fail(where, f"pedestrians[{i}].{what}", f"expected the name of one other group, got {ref!r} "
                      f"(groups: {', '.join(repr(n) for n in names)})")
            if ref == g.name:
                _fail(where, f"pedestrians[{i}].{what}", f"a group cannot name itself ({ref!r}); "
                      "use leader = \"first\" for a group led by its first pedestrian")
    for i in range(len(groups)):
        seen, k = {i}, i
        while groups[k].leader not in ("", "first"):
            k = names.index(groups[k].leader)
            if k in seen:
                _fail(where, f"pedestrians[{i}].leader", "leaders form a cycle")
            seen.add(k)
    out = list(groups)
    for i, g in enumerate(groups):
        if g.same_count:
            model = groups[names.index(g.same_count)]
            if model.same_count:
                _fail(where, f"pedestrians[{i}].same_count", f"{g.same_count!r} takes its count from "
                      "another group itself; name a group with a count")
            out[i] = replace(g, count=model.count)
            _check_density(where, f"pedestrians[{i}]", model.count[1], g.start)
    for i, g in enumerate(groups):
        if g.start.kind == "near":  # placed by pedestrians already placed: a group listed before
            k = names.index(g.start.group)
            if k > i:
                _fail(where, f"pedestrians[{i}].start.near", f"{g.start.group!r} must be listed before this group")
            out[i] = replace(g, count=(0, out[k].count[1]) if g.start.only else out[k].count)
    return tuple(out)


def start_area(region: Region) -> float | None:
    """Area (m^2) of a start region (``None`` for a kind without a fixed area)."""
    v = region.values
    if region.kind in ("rect", "robot_relative"):
        return (v[1] - v[0]) * (v[3] - v[2])
    if region.kind == "ring":
        share = min(abs(region.angles[1] - region.angles[0]), 360.0) / 360.0
        return share * math.pi * (v[1] ** 2 - v[0] ** 2)
    return None


def start_density(most: float, region: Region) -> float | None:
    """Pedestrians beyond the first per m^2 of ``region`` (``inf`` for several on no area;
    ``None`` for a region kind without a fixed area)."""
    area = start_area(region)
    if area is None:
        return None
    extra = max(most - 1, 0)
    if extra == 0:
        return 0.0
    return math.inf if area <= 0 else extra / area


def _check_density(where: str, key: str, most: float, start: Region):
    """A group's start region holds at most ``MAX_START_DENSITY`` pedestrians per m^2 (beyond the first)."""
    dens = start_density(most, start)
    if dens is not None and dens > MAX_START_DENSITY:
        area = start_area(start)
        what = "a region of no area" if area <= 0 else f"{dens:.2f} per m^2 beyond the first"
        _fail(where, f"{key}.count", f"up to {int(most)} pedestrians in a start region of {area:.2f} m^2 "
              f"({what}); at most {MAX_START_DENSITY:g} per m^2 (enlarge {key}.start or lower the count)")


def parse_family(data: dict, where: str, default_name: str = "") -> Family:
    """Validate a parsed TOML document and build the :class:`Family` (errors name ``where``)."""
    _check_keys(where, "", data, _TOP_KEYS)
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name.replace("_", "").replace("-", "").isalnum():
        _fail(where, "name", f"expected a word (letters, digits, _ or -), got {name!r}")
    lay = data.get("layout")
    if not isinstance(lay, dict) or "name" not in lay:
        _fail(where, "layout.name", "missing (one of " + ", ".join(LAYOUTS) + ")")
    if lay["name"] not in LAYOUTS:
        _fail(where, "layout.name", f"unknown layout {lay['name']!r}; known: {', '.join(LAYOUTS)}")
    allowed = LAYOUT_PARAMS[lay["name"]]
    _check_keys(where, "layout", lay, set(allowed) | {"name"})
    params = {k: _number(where, f"layout.{k}", v, *allowed[k]) for k, v in lay.items() if k != "name"}
    layout = LAYOUTS[lay["name"]](**params)
    win = data.get("window", {})
    _check_keys(where, "window", win, _WINDOW_KEYS)
    length = _number(where, "window.length", win.get("length", 8.0), 0.5, 600.0)
    rate = check_rate(win.get("rate", 5.0), f"{where}: window.rate")
    rob = data.get("robot")
    if rob is None:
        _fail(where, "robot", "missing")
    _check_keys(where, "robot", rob, _ROBOT_KEYS)
    for req in ("start", "goal"):
        if req not in rob:
            _fail(where, f"robot.{req}", "missing")
    r_start = _region(where, "robot.start", rob["start"], goal=False)
    r_goal = _region(where, "robot.goal", rob["goal"], goal=True)
    if r_start.kind == "robot_relative" or r_goal.kind == "robot_relative":
        _fail(where, "robot.start", "the robot cannot be placed relative to itself")
    r_via = _via(where, "robot.via", rob.get("via", []))
    robot = RobotSpec(
        start=r_start, goal=r_goal, via=r_via,
        speed=_range(where, "robot.speed", rob.get("speed", [0.8, 1.0]), 0.05, 2.5),
        clearance=_range(where, "robot.clearance", rob.get("clearance", [0.5, 0.5]), 0.0, 3.0),
        hesitation=_range(where, "robot.hesitation", rob.get("hesitation", [0.0, 0.0]), 0.0, 1.0),
        jerkiness=_range(where, "robot.jerkiness", rob.get("jerkiness", [0.0, 0.0]), 0.0, 1.0),
    )
    rs = r_start.centre()
    if rs is None:
        rs = np.array(r_start.center)
    rg = np.array(r_via[0]) if r_via else r_goal.centre(start_centre=rs)
    if rg is None:
        rg = 2 * np.array(r_goal.center) - rs
    d = rg - rs
    if np.linalg.norm(d) < 1e-6:
        _fail(where, "robot.goal", "the robot's goal coincides with its start")
    r_dir = d / np.linalg.norm(d)
    for part, reg in (("start", r_start), ("goal", r_goal)):
        pts = reg.corners()
        if len(pts) and not layout.inside(pts).all():
            _fail(where, f"robot.{part}", f"region reaches outside the {layout.name!r} layout's free space")
    peds = data.get("pedestrians")
    if not isinstance(peds, list) or not peds:
        _fail(where, "pedestrians", "expected at least one [[pedestrians]] group")
    groups = tuple(_parse_group(where, i, g, layout, rs, r_dir) for i, g in enumerate(peds))
    groups = _check_context(where, groups)
    if sum(g.count[1] for g in groups) < 1:
        _fail(where, "pedestrians", "the groups' counts allow no pedestrian at all")
    desc = data.get("description", "")
    ref = data.get("reference", "")
    if not isinstance(desc, str) or not isinstance(ref, str):
        _fail(where, "description", "expected a string")
    weight = _number(where, "weight", data.get("weight", 1.0), 0.0, 1e6)
    styles = data.get("robot_styles")
    if styles is not None and (not isinstance(styles, list) or not all(isinstance(x, str) for x in styles)):
        _fail(where, "robot_styles", f"expected a list of robot style profile names, got {styles!r}")
    return Family(name=name, description=desc, layout=layout, robot=robot, groups=groups,
                  window=length, rate=rate, reference=ref, path=where, weight=weight,
                  robot_styles=None if styles is None else tuple(styles))


def check_rate(rate, where: str) -> float:
    """A recording rate must be positive and divide the physics rate (20 Hz)."""
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not rate > 0:
        raise UserError(f"{where}: expected a positive rate in Hz, got {rate!r}")
    k = PHYSICS_RATE / rate
    if abs(k - round(k)) > 1e-9 or round(k) < 1:
        raise UserError(f"{where}: {rate} Hz does not divide the {PHYSICS_RATE:g} Hz physics rate "
                        "(use e.g. 20, 10, 5, 4, 2.5, 2 or 1)")
    return float(rate)


def read_toml(path: str | Path) -> dict:
    """A TOML file as a dict; every way it can fail is one :class:`UserError` naming the file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise UserError(f"{path}: no such scenario file") from None
    except IsADirectoryError:
        raise UserError(f"{path}: is a folder, not a scenario file") from None
    except OSError as e:
        raise UserError(f"{path}: cannot read ({e.strerror or e})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise UserError(f"{path}: not UTF-8 text (byte 0x{raw[e.start]:02x} on line {line}); "
                        "TOML files are UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise UserError(f"{path}: not valid TOML ({e})") from None
    except RecursionError:
        # tomllib parses nested arrays and inline tables recursively
        raise UserError(f"{path}: not valid TOML (arrays or tables nested too deeply)") from None
