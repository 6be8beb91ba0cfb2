"""Entity paths, colours and annotation contexts shared by the recording writer and the live renderer.

Class ids are label indices (``DatasetInfo.node_label_vocabs``) or agent-type codes
(``DatasetInfo.agent_types``), so a class colour in the viewer maps back to the record's
integers without a lookup table of our own.
"""

from __future__ import annotations

import numpy as np

from stars.record import ROBOT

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


def class_color(k: int) -> tuple[int, int, int]:
    return tuple(int(c) for c in PALETTE[k % len(PALETTE)])


def agent_type_classes(agent_types) -> list[tuple[int, str, tuple[int, int, int]]]:
    """``(class id, name, colour)`` per agent type code; the robot is red, others from the palette."""
    out, k = [], 0
    for code, name in enumerate(agent_types):
        if name == ROBOT:
            out.append((code, name, ROBOT_COLOR))
        else:
            out.append((code, name, class_color(k)))
            k += 1
    return out


def label_classes(vocab) -> list[tuple[int, str, tuple[int, int, int]]]:
    """``(class id, name, colour)`` per class of one node label, plus ``robot`` and ``unlabelled``.

    The two extra ids (``len(vocab)`` and ``len(vocab) + 1``) colour the latent points of nodes
    that carry no label: the robot, and people whose label is ``-1``.
    """
    out = [(k, str(name), class_color(k)) for k, name in enumerate(vocab)]
    out.append((len(vocab), "robot", ROBOT_COLOR))
    out.append((len(vocab) + 1, "unlabelled", (200, 200, 200)))
    return out


def annotation_context(classes):
    """An ``rr.AnnotationContext`` from ``(id, name, colour)`` triples."""
    import rerun as rr

    return rr.AnnotationContext(
        [rr.ClassDescription(info=rr.AnnotationInfo(id=i, label=name, color=color)) for i, name, color in classes]
    )


def label_path(name: str) -> str:
    return f"{LABELS}/{name}"


def latent_path(name: str) -> str:
    return f"{LATENT}/{name}"
