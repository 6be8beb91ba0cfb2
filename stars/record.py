"""The scenario record: one interaction window, the unit every part of STARS exchanges.

A window (the paper's interaction scenario ``x``, Sec. 3.1) holds, for ``N`` agents over ``T``
steps:

- ``tau [N]`` agent types, integer codes into the dataset's ``agent_types`` vocabulary;
- ``tracks [N, T, 3]`` x, y (metres) and heading (radians) in one world frame;
- ``valid [N, T]`` the valid mask ``m``;
- ``node_attrs [N, d_v]`` node attributes, zero where the dataset and type have none; whether a
  type *has* attributes is the dataset's ``has_attributes`` flag, never guessed from zeros;
- ``node_labels {name: [N]}`` integer node labels, ``-1`` where none;
- ``graph_labels {name: int}`` graph labels, ``-1`` where none;
- ``pair_labels {name: [N, N]}`` labels of ordered pairs (e.g. same group), ``-1`` where none;
- ``walls [W, 4]`` static wall segments ``x0, y0, x1, y1`` (empty where unknown), for viewers;
- metadata: ``group`` (the unit of splitting: scene, participant, scenario instance),
  ``rate`` (Hz), ``t0`` (start time in seconds) and ``meta`` (JSON-serialisable extras).

The vocabularies, attribute dimension and flags live once per dataset in :class:`DatasetInfo`.
Tracks are the canonical data; edge features are derived from them (``stars.graph``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from stars.errors import RecordError

ROBOT = "robot"
HUMAN = "human"


def _tuple_of_str(values, what: str) -> tuple[str, ...]:
    out = tuple(str(v) for v in values)
    if len(set(out)) != len(out):
        raise RecordError(f"{what}: duplicate entries in {list(out)}")
    return out


@dataclass(frozen=True)
class DatasetInfo:
    """What is fixed for every window of one dataset: vocabularies, attribute layout, rate."""

    name: str
    """Dataset name, e.g. ``"synthetic"``, ``"navwareset"``, ``"eth_ucy"``."""
    agent_types: tuple[str, ...] = (ROBOT, HUMAN)
    """Agent-type vocabulary; ``tau`` holds indices into it. Must contain ``"robot"``."""
    node_attr_dim: int = 0
    """``d_v``: width of ``node_attrs`` (0 when the dataset has no node attributes)."""
    has_attributes: dict[str, bool] = field(default_factory=dict)
    """Per agent type: does that type carry real (non-placeholder) attributes."""
    node_label_vocabs: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Per node-label name, its class names; labels are indices into it."""
    graph_label_vocabs: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Per graph-label name, its class names."""
    pair_label_vocabs: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Per pair-label name, its class names."""
    rate: float = 0.0
    """Nominal sampling rate in Hz of the stored windows (0 = varies per window)."""
    window_steps: int = 0
    """Nominal ``T`` of the stored windows (0 = varies per window)."""
    attrs: dict[str, Any] = field(default_factory=dict)
    """Free JSON-serialisable dataset metadata (source, licence, generator settings)."""

    def __post_init__(self):
        object.__setattr__(self, "agent_types", _tuple_of_str(self.agent_types, "agent_types"))
        if ROBOT not in self.agent_types:
            raise RecordError(f"agent_types: must contain {ROBOT!r}, got {list(self.agent_types)}")
        if int(self.node_attr_dim) < 0:
            raise RecordError(f"node_attr_dim: must be >= 0, got {self.node_attr_dim}")
        object.__setattr__(self, "node_attr_dim", int(self.node_attr_dim))
        flags = {str(k): bool(v) for k, v in self.has_attributes.items()}
        for k in flags:
            if k not in self.agent_types:
                raise RecordError(f"has_attributes: unknown agent type {k!r}")
        flags = {t: flags.get(t, False) for t in self.agent_types}
        if any(flags.values()) and self.node_attr_dim == 0:
            raise RecordError("has_attributes: a type has attributes but node_attr_dim is 0")
        object.__setattr__(self, "has_attributes", flags)
        for name in ("node_label_vocabs", "graph_label_vocabs", "pair_label_vocabs"):
            vocabs = {str(k): _tuple_of_str(v, f"{name}[{k!r}]") for k, v in getattr(self, name).items()}
            object.__setattr__(self, name, vocabs)

    @property
    def robot_code(self) -> int:
        return self.agent_types.index(ROBOT)

    def type_code(self, name: str) -> int:
        try:
            return self.agent_types.index(name)
        except ValueError:
            raise RecordError(f"unknown agent type {name!r}; known: {list(self.agent_types)}") from None

    def has_attributes_mask(self, tau: np.ndarray) -> np.ndarray:
        """``[N] bool``: which nodes carry real attributes, from the per-type flag."""
        flags = np.array([self.has_attributes[t] for t in self.agent_types], dtype=bool)
        return flags[np.asarray(tau)]

    def to_json(self) -> str:
        return json.dumps(
            {
                "name": self.name,
                "agent_types": list(self.agent_types),
                "node_attr_dim": self.node_attr_dim,
                "has_attributes": self.has_attributes,
                "node_label_vocabs": {k: list(v) for k, v in self.node_label_vocabs.items()},
                "graph_label_vocabs": {k: list(v) for k, v in self.graph_label_vocabs.items()},
                "pair_label_vocabs": {k: list(v) for k, v in self.pair_label_vocabs.items()},
                "rate": self.rate,
                "window_steps": self.window_steps,
                "attrs": self.attrs,
            },
            sort_keys=True,
        )

    @classmethod
    def from_json(cls, text: str) -> DatasetInfo:
        d = json.loads(text)
        return cls(
            name=d["name"],
            agent_types=tuple(d["agent_types"]),
            node_attr_dim=d["node_attr_dim"],
            has_attributes=d["has_attributes"],
            node_label_vocabs={k: tuple(v) for k, v in d["node_label_vocabs"].items()},
            graph_label_vocabs={k: tuple(v) for k, v in d["graph_label_vocabs"].items()},
            pair_label_vocabs={k: tuple(v) for k, v in d.get("pair_label_vocabs", {}).items()},
            rate=float(d.get("rate", 0.0)),
            window_steps=int(d.get("window_steps", 0)),
            attrs=d.get("attrs", {}),
        )


@dataclass
class Scenario:
    """One interaction window. Build it with arrays; call :meth:`validate` against its dataset.

    Arrays are converted to canonical dtypes on construction: ``tau`` int64, ``tracks`` and
    ``node_attrs`` and ``walls`` float32, ``valid`` bool, labels int64. Track values at invalid
    steps are set to zero so that equal windows are equal arrays.
    """

    tau: np.ndarray
    tracks: np.ndarray
    valid: np.ndarray
    node_attrs: np.ndarray | None = None
    node_labels: dict[str, np.ndarray] = field(default_factory=dict)
    graph_labels: dict[str, int] = field(default_factory=dict)
    pair_labels: dict[str, np.ndarray] = field(default_factory=dict)
    walls: np.ndarray | None = None
    group: str = ""
    rate: float = 1.0
    t0: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        self.tau = np.asarray(self.tau, dtype=np.int64)
        self.tracks = np.asarray(self.tracks, dtype=np.float32)
        self.valid = np.asarray(self.valid, dtype=bool)
        if self.tracks.ndim == 3 and self.valid.shape == self.tracks.shape[:2]:
            self.tracks = np.where(self.valid[..., None], self.tracks, np.float32(0.0))
        n = self.tau.shape[0] if self.tau.ndim == 1 else 0
        if self.node_attrs is None:
            self.node_attrs = np.zeros((n, 0), dtype=np.float32)
        self.node_attrs = np.asarray(self.node_attrs, dtype=np.float32)
        self.node_labels = {str(k): np.asarray(v, dtype=np.int64) for k, v in self.node_labels.items()}
        self.graph_labels = {str(k): int(v) for k, v in self.graph_labels.items()}
        self.pair_labels = {str(k): np.asarray(v, dtype=np.int64) for k, v in self.pair_labels.items()}
        self.walls = np.zeros((0, 4), np.float32) if self.walls is None else np.asarray(self.walls, np.float32)
        self.group = str(self.group)
        self.rate = float(self.rate)
        self.t0 = float(self.t0)

    @property
    def num_agents(self) -> int:
        return int(self.tau.shape[0])

    @property
    def num_steps(self) -> int:
        return int(self.tracks.shape[1])

    @property
    def duration(self) -> float:
        return self.num_steps / self.rate

    def validate(self, info: DatasetInfo, where: str = "scenario") -> Scenario:
        """Check shapes, types, finiteness and labels; raise :class:`RecordError` naming the field.

        ``where`` prefixes the message (e.g. the source file and window) so the user can find it.
        Returns ``self`` so that construction and validation chain.
        """

        def fail(msg: str):
            raise RecordError(f"{where}: {msg}")

        if self.tau.ndim != 1:
            fail(f"tau: expected shape [N], got {self.tau.shape}")
        n = self.num_agents
        if n < 2:
            fail(f"tau: a window needs at least 2 agents, got N={n}")
        if self.tracks.ndim != 3 or self.tracks.shape[0] != n or self.tracks.shape[2] != 3:
            fail(f"tracks: expected shape [N={n}, T, 3], got {self.tracks.shape}")
        t = self.num_steps
        if t < 1:
            fail("tracks: a window needs at least 1 step")
        if self.valid.shape != (n, t):
            fail(f"valid: expected shape [N={n}, T={t}], got {self.valid.shape}")
        bad = np.flatnonzero((self.tau < 0) | (self.tau >= len(info.agent_types)))
        if bad.size:
            fail(f"tau[{bad[0]}]: unknown agent type code {self.tau[bad[0]]} "
                 f"(vocabulary {list(info.agent_types)})")
        finite = np.isfinite(self.tracks).all(axis=-1) | ~self.valid
        if not finite.all():
            i, s = np.argwhere(~finite)[0]
            fail(f"tracks[{i}, {s}]: non-finite value {self.tracks[i, s].tolist()} at a valid step")
        if not (self.valid.sum(axis=0) >= 2).any():
            fail("valid: no step at which at least two agents are observed together")
        if self.node_attrs.shape != (n, info.node_attr_dim):
            fail(f"node_attrs: expected shape [N={n}, d_v={info.node_attr_dim}], got {self.node_attrs.shape}")
        if not np.isfinite(self.node_attrs).all():
            i = int(np.argwhere(~np.isfinite(self.node_attrs))[0][0])
            fail(f"node_attrs[{i}]: non-finite value")
        for name, lab in self.node_labels.items():
            vocab = info.node_label_vocabs.get(name)
            if vocab is None:
                fail(f"node_labels[{name!r}]: not in the dataset's node label vocabularies "
                     f"{sorted(info.node_label_vocabs)}")
            if lab.shape != (n,):
                fail(f"node_labels[{name!r}]: expected shape [N={n}], got {lab.shape}")
            bad = np.flatnonzero((lab < -1) | (lab >= len(vocab)))
            if bad.size:
                fail(f"node_labels[{name!r}][{bad[0]}]: value {lab[bad[0]]} outside -1..{len(vocab) - 1}")
        for name, lab in self.graph_labels.items():
            vocab = info.graph_label_vocabs.get(name)
            if vocab is None:
                fail(f"graph_labels[{name!r}]: not in the dataset's graph label vocabularies "
                     f"{sorted(info.graph_label_vocabs)}")
            if not -1 <= lab < len(vocab):
                fail(f"graph_labels[{name!r}]: value {lab} outside -1..{len(vocab) - 1}")
        for name, lab in self.pair_labels.items():
            vocab = info.pair_label_vocabs.get(name)
            if vocab is None:
                fail(f"pair_labels[{name!r}]: not in the dataset's pair label vocabularies "
                     f"{sorted(info.pair_label_vocabs)}")
            if lab.shape != (n, n):
                fail(f"pair_labels[{name!r}]: expected shape [N={n}, N={n}], got {lab.shape}")
            if ((lab < -1) | (lab >= len(vocab))).any():
                i, j = np.argwhere((lab < -1) | (lab >= len(vocab)))[0]
                fail(f"pair_labels[{name!r}][{i}, {j}]: value {lab[i, j]} outside -1..{len(vocab) - 1}")
        if self.walls.ndim != 2 or self.walls.shape[1] != 4 or not np.isfinite(self.walls).all():
            fail(f"walls: expected finite shape [W, 4], got {self.walls.shape}")
        if not (math.isfinite(self.rate) and self.rate > 0):
            fail(f"rate: must be a positive number of Hz, got {self.rate}")
        if not math.isfinite(self.t0):
            fail(f"t0: must be finite, got {self.t0}")
        try:
            json.dumps(self.meta)
        except (TypeError, ValueError) as e:
            fail(f"meta: not JSON-serialisable ({e})")
        return self

    def equals(self, other: Scenario) -> bool:
        """Exact equality of every array, label and metadata field (for round-trip tests)."""
        if not isinstance(other, Scenario):
            return False
        arrays = ("tau", "tracks", "valid", "node_attrs", "walls")
        if any(not np.array_equal(getattr(self, a), getattr(other, a)) for a in arrays):
            return False
        for a in ("node_labels", "pair_labels"):
            x, y = getattr(self, a), getattr(other, a)
            if x.keys() != y.keys() or any(not np.array_equal(x[k], y[k]) for k in x):
                return False
        return (
            self.graph_labels == other.graph_labels
            and self.group == other.group
            and self.rate == other.rate
            and self.t0 == other.t0
            and self.meta == other.meta
        )
