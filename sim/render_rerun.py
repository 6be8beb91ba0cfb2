"""Live rerun rendering of a simulated episode (``render_mode="rerun"``).

The environment makes one :class:`RerunRenderer` per episode and calls :meth:`RerunRenderer.log`
at every recorded step; the data stream to a viewer as the episode runs. The entity layout and
colours are those of ``stars view`` (:mod:`stars.viewer.style`), so a live rollout and a
recording of the stored windows look alike. Each step is one ``log`` call per entity with all
agents in it (a live stream cannot be sent in columns ahead of time).

Where the data go:

- ``spawn=True``: a new viewer is started and the episode streams to it;
- ``path=...``: written to that ``.rrd`` file (atomically, when :meth:`close` is called);
- both: to the viewer and the file;
- neither: streamed to a viewer already running on the default port (start one with ``rerun``).
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import numpy as np

from stars.errors import UserError
from stars.record import ROBOT
from stars.viewer import require_rerun, style

VIEWER_PORT = 9876
"""Port of the rerun viewer that ``spawn=False`` without a ``path`` streams to (rerun's default)."""


def _require_viewer(port: int) -> None:
    """Fail at once (not after a timeout at the end) when no viewer listens on ``port``."""
    import socket

    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return
    except OSError:
        raise UserError(f"no rerun viewer is listening on 127.0.0.1:{port}; start one with `rerun`, "
                        "or render with spawn=True or a path") from None


def _default_vocabs() -> dict[str, tuple[str, ...]]:
    from stars.vocab import ACTIONS, NODE_LABEL_CAUSE, NODE_LABEL_OBSERVED

    return {NODE_LABEL_CAUSE: ACTIONS, NODE_LABEL_OBSERVED: ACTIONS}


class RerunRenderer:
    """Stream an episode to rerun, one call of :meth:`log` per step.

    Args:
        walls: ``[W, 4]`` static wall segments ``x0, y0, x1, y1``.
        agent_types: the type name of each of the ``N`` agents (``"robot"`` drawn red).
        radii: ``[N]`` body radii in metres.
        recording_name: shown in the viewer (e.g. the scenario family and seed).
        spawn: start a viewer and stream to it.
        path: also (or instead) write the recording to this ``.rrd`` file.
        label_vocabs: class names of the node labels passed to :meth:`log` (default: the
            ``cause`` and ``observed`` action vocabularies).
        trail_seconds: length of the drawn trails.
    """

    def __init__(self, walls: np.ndarray, agent_types: list[str], radii: np.ndarray, recording_name: str,
                 spawn: bool = False, path: str | os.PathLike | None = None,
                 label_vocabs: dict[str, tuple[str, ...]] | None = None,
                 trail_seconds: float = style.TRAIL_SECONDS):
        rr = require_rerun()
        from stars.viewer.recording import APP_ID, blueprint, rerun_executable
        from stars.viewer.scene import log_series_styles

        self.radii = np.asarray(radii, np.float32).reshape(-1)
        n = self.radii.shape[0]
        names = [str(t) for t in agent_types]
        if len(names) != n:
            raise ValueError(f"agent_types: expected one type per agent (N={n}), got {len(names)}")
        vocab = [ROBOT] + sorted(set(names) - {ROBOT})
        self.type_names = vocab
        self.tau = np.array([vocab.index(t) for t in names], np.uint16)
        self.is_robot = np.array([t == ROBOT for t in names])
        self.vocabs = dict(label_vocabs) if label_vocabs is not None else _default_vocabs()
        self.trail_seconds = float(trail_seconds)
        self._hist_xy: list[np.ndarray] = []
        self._hist_t: list[float] = []
        self._iu, self._ju = np.triu_indices(n, 1)

        self.rec = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())
        bp = blueprint(with_latents=False)
        self.path = Path(path) if path is not None else None
        self._tmp = (self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
                     if self.path is not None else None)
        if spawn:
            rr.spawn(connect=False, executable_path=rerun_executable())
        if spawn and self._tmp is not None:
            self.rec.set_sinks(rr.GrpcSink(), rr.FileSink(self._tmp), default_blueprint=bp)
        elif self._tmp is not None:
            self.rec.save(self._tmp, default_blueprint=bp)
        else:
            _require_viewer(VIEWER_PORT)
            self.rec.connect_grpc(default_blueprint=bp)
        self.rec.send_recording_name(str(recording_name))
        self._closed = False

        walls = np.asarray(walls, np.float32).reshape(-1, 4)
        if len(walls):
            self.rec.log(style.WALLS, rr.LineStrips2D(style.to_view(walls.reshape(-1, 2, 2)), colors=style.WALL_COLOR,
                                                      radii=0.05, draw_order=style.DRAW_ORDER["walls"]), static=True)
        self.rec.log(style.AGENTS, style.annotation_context(style.agent_type_classes(vocab)), static=True)
        for name, classes in self.vocabs.items():
            self.rec.log(style.label_path(name), style.annotation_context(style.label_classes(classes)),
                         static=True)
        style.log_draw_orders(self.rec, list(self.vocabs))
        log_series_styles(self.rec)

    def log(self, t: float, xy: np.ndarray, heading: np.ndarray, labels: dict[str, np.ndarray] | None = None) -> None:
        """Log one step at time ``t`` (seconds): ``xy [N, 2]``, ``heading [N]``, labels ``{name: [N]}``.

        Agents whose position is not finite (not yet spawned, or gone) are not drawn.
        """
        import rerun as rr

        if self._closed:
            raise RuntimeError("RerunRenderer.log after close()")
        xy = np.asarray(xy, np.float32).reshape(-1, 2)
        heading = np.asarray(heading, np.float32).reshape(-1)
        here = np.isfinite(xy).all(axis=1) & np.isfinite(heading)
        rec = self.rec
        rec.set_time(style.TIMELINE, duration=float(t))

        p = style.to_view(xy[here])
        rec.log(style.AGENTS, rr.Points2D(p, radii=self.radii[here], class_ids=self.tau[here],
                                          labels=[str(i) for i in np.flatnonzero(here)]))
        vec = style.to_view(style.HEADING_LENGTH * np.stack([np.cos(heading[here]), np.sin(heading[here])], axis=-1))
        rec.log(style.HEADINGS, rr.Arrows2D(origins=p, vectors=vec, colors=(40, 40, 40), radii=0.04))

        # Trails from the recent history, padded by each agent's earliest kept position.
        self._hist_xy.append(xy)
        self._hist_t.append(float(t))
        while len(self._hist_t) > 1 and self._hist_t[-1] - self._hist_t[0] > self.trail_seconds:
            self._hist_xy.pop(0)
            self._hist_t.pop(0)
        hist = np.stack(self._hist_xy, axis=1)  # [N, K, 2]
        ok = np.isfinite(hist).all(axis=-1)
        k = np.arange(hist.shape[1])
        # Only the unbroken run of finite positions that ends now is drawn.
        start = np.where(~ok, k[None, :], -1).max(axis=1) + 1
        idx = np.maximum(k[None, :], start[:, None])
        tr = hist[np.arange(len(hist))[:, None], np.minimum(idx, hist.shape[1] - 1)]
        rec.log(style.TRAILS, rr.LineStrips2D(style.to_view(tr[here]), radii=0.03,
                                              colors=np.where(self.is_robot[here, None],
                                                              np.array(style.ROBOT_COLOR + (style.TRAIL_ALPHA,)),
                                                              np.array((120, 120, 120, style.TRAIL_ALPHA))).astype(np.uint8)))

        pair = here[self._iu] & here[self._ju]
        segs = style.to_view(np.stack([xy[self._iu[pair]], xy[self._ju[pair]]], axis=1))
        rec.log(style.GRAPH, rr.LineStrips2D(segs, radii=style.GRAPH_RADIUS, colors=style.GRAPH_COLOR))

        names = list(self.vocabs)
        for depth, name in enumerate(names):
            lab = None if labels is None else labels.get(name)
            if lab is None:
                continue
            lab = np.asarray(lab).reshape(-1)
            has = here & (lab >= 0) & ~self.is_robot  # labels are the pedestrians' (toward the robot)
            rec.log(style.label_path(name), rr.Points2D(
                style.to_view(xy[has]), radii=self.radii[has] + style.HALO_STEP * (len(names) - depth),
                class_ids=lab[has].astype(np.uint16)))

        robots, people = np.flatnonzero(self.is_robot & here), np.flatnonzero(~self.is_robot & here)
        if robots.size and people.size:
            d = np.linalg.norm(xy[robots][:, None] - xy[people][None, :], axis=-1)
            rec.log(style.PLOT_DISTANCE, rr.Scalars(float(d.min())))
        if len(self._hist_t) >= 2 and self._hist_t[-1] > self._hist_t[-2]:
            v = np.linalg.norm(self._hist_xy[-1] - self._hist_xy[-2], axis=-1) / (self._hist_t[-1] - self._hist_t[-2])
            if robots.size and np.isfinite(v[robots[0]]):
                rec.log(style.PLOT_SPEED_ROBOT, rr.Scalars(float(v[robots[0]])))
            vp = v[people][np.isfinite(v[people])] if people.size else v[:0]
            if vp.size:
                rec.log(style.PLOT_SPEED_PEOPLE, rr.Scalars(float(vp.mean())))

    def close(self) -> None:
        """Flush the stream; with a ``path``, move the finished file into place."""
        if self._closed:
            return
        self._closed = True
        self.rec.flush()
        self.rec.disconnect()
        if self._tmp is not None:
            os.replace(self._tmp, self.path)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        if exc_type is not None and self._tmp is not None:
            self._closed = True
            self.rec.disconnect()
            self._tmp.unlink(missing_ok=True)
            return
        self.close()
