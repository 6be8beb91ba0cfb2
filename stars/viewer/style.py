"""Entity paths, colours and annotation contexts shared by the recording writer and the live renderer.

Class ids are label indices (``DatasetInfo.node_label_vocabs``) or agent-type codes
(``DatasetInfo.agent_types``), so a class colour in the viewer maps back to the record's
integers without a lookup table of our own.
"""

from __future__ import annotations

import numpy as np

from stars.record import HUMAN, ROBOT

TIMELINE = "time"
"""The one timeline of every recording: a duration in seconds (``Scenario.t0`` + step / rate)."""

SCENE = "scene"
WALLS = f"{SCENE}/walls"
AGENTS = f"{SCENE}/agents"
HEADINGS = f"{SCENE}/headings"
TRAILS = f"{SCENE}/trails"
GRAPH = f"{SCENE}/graph"
LABELS = f"{SCENE}/labels"
"""Parent of one halo entity per node label: ``scene/labels/<name>``."""
LATENT = "latent"
LATENT_TRAILS = f"{LATENT}/trails"
PLOTS = "plots"
PLOT_DISTANCE = f"{PLOTS}/distance/min_robot_person"
PLOT_SPEED_ROBOT = f"{PLOTS}/speed/robot"
PLOT_SPEED_PEOPLE = f"{PLOTS}/speed/pedestrians_mean"

# Colour-blind-friendly qualitative palette (Okabe-Ito, then Tableau for more classes).
PALETTE = np.array(
    [
        (0, 114, 178), (230, 159, 0), (0, 158, 115), (204, 121, 167), (86, 180, 233),
        (240, 228, 66), (148, 103, 189), (140, 86, 75), (127, 127, 127), (188, 189, 34),
        (23, 190, 207), (255, 152, 150),
    ],
    dtype=np.uint8,
)
ROBOT_COLOR = (213, 40, 40)
HUMAN_COLOR = (70, 70, 70)
OTHER_TYPE_COLORS = ((120, 80, 40), (40, 90, 120), (100, 60, 120))
WALL_COLOR = (60, 60, 60)
GRAPH_COLOR = (150, 150, 150, 160)
TRAIL_ALPHA = 140

AGENT_RADIUS = 0.25
"""Default drawn radius of a person (metres) when the record carries none."""
ROBOT_RADIUS = 0.35
HALO_STEP = 0.12
"""Each node label's halo is this much wider than the one inside it (first label outermost)."""
HEADING_LENGTH = 0.6
TRAIL_SECONDS = 2.0
GRAPH_RADIUS = 0.015
"""Line radius of an interaction-graph edge at uniform attention (and without a run)."""


FLIP_Y = np.array([1.0, -1.0], np.float32)


def to_view(xy: np.ndarray) -> np.ndarray:
    """World ``[..., 2]`` (x right, y up) to rerun's 2-D view space, whose y axis points down.

    rerun draws 2-D views with y downwards, like an image (rerun issue #1387), which would show
    every scene mirrored (a person passing on the robot's left would appear on its right).
    Positions are therefore logged as ``(x, -y)``; hovered coordinates in the viewer read
    ``-y``.
    """
    return (np.asarray(xy, np.float32) * FLIP_Y).astype(np.float32)


def class_color(k: int) -> tuple[int, int, int]:
    return tuple(int(c) for c in PALETTE[k % len(PALETTE)])


def agent_type_classes(agent_types) -> list[tuple[int, str, tuple[int, int, int]]]:
    """``(class id, name, colour)`` per agent type code: robot red, people dark grey, others muted.

    People stay neutral so that the label halos around them carry the colour.
    """
    out, k = [], 0
    for code, name in enumerate(agent_types):
        if name == ROBOT:
            out.append((code, name, ROBOT_COLOR))
        elif name == HUMAN:
            out.append((code, name, HUMAN_COLOR))
        else:
            out.append((code, name, OTHER_TYPE_COLORS[k % len(OTHER_TYPE_COLORS)]))
            k += 1
    return out


def label_classes(vocab) -> list[tuple[int, str, tuple[int, int, int]]]:
    """``(class id, name, colour)`` per class of one node label (ids are the label indices)."""
    return [(k, str(name), class_color(k)) for k, name in enumerate(vocab)]


def annotation_context(classes):
    """An ``rr.AnnotationContext`` from ``(id, name, colour)`` triples."""
    import rerun as rr

    return rr.AnnotationContext(
        [rr.ClassDescription(info=rr.AnnotationInfo(id=i, label=name, color=color)) for i, name, color in classes]
    )


DRAW_ORDER = {"walls": 10.0, "graph": 15.0, "trails": 18.0, "labels": 20.0, "agents": 30.0, "headings": 35.0}
"""2-D draw order (higher on top); label halos take ``labels + depth`` so inner rings lie above outer."""


def log_draw_orders(rec, label_names, root: str = SCENE) -> None:
    """Static draw orders of the scene (or latent) entities under ``root``, logged once."""
    import rerun as rr

    d = DRAW_ORDER
    rec.log(f"{root}/agents", rr.Points2D.from_fields(draw_order=d["agents"]), static=True)
    rec.log(f"{root}/trails", rr.LineStrips2D.from_fields(draw_order=d["trails"]), static=True)
    if root == SCENE:
        rec.log(HEADINGS, rr.Arrows2D.from_fields(draw_order=d["headings"]), static=True)
        rec.log(GRAPH, rr.LineStrips2D.from_fields(draw_order=d["graph"]), static=True)
    for depth, name in enumerate(label_names):
        rec.log(f"{root}/labels/{name}", rr.Points2D.from_fields(draw_order=d["labels"] + depth), static=True)


def label_path(name: str) -> str:
    return f"{LABELS}/{name}"


def latent_path(name: str) -> str:
    return f"{LATENT}/{name}"
