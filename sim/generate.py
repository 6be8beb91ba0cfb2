"""``stars generate``: simulate labelled windows from the scenario catalogue into a store.

Window ``i`` draws everything (focus intent, family, starts, goals, speeds, modes, the robot's
style, the behaviours' noise, label noise) from ``numpy.random.SeedSequence([seed, i])``, so
the bytes of a window depend only on ``(seed, i)`` and the settings: never on the number of
workers, nor on which shard (``--index-range``) produced it. Shards merge (``stars merge``)
into the file a single run writes.

Each window becomes a :class:`stars.record.Scenario`: tracks ``[N, T, 3]`` at ``--rate`` Hz
for ``--window`` seconds, types (robot, human), the robot's node attributes (592 values, see
:func:`sim.rollout.robot_attributes`; pedestrians zero, ``has_attributes`` robot only), node
labels ``cause`` (the mode the pedestrian acted under; a mode whose trigger never fired
produced base-walker motion and is stored as ``not_consider``, the assigned mode stays in
``meta["assigned"]``) and ``observed`` (``stars.labels.label_actions`` on the tracks alone),
graph labels ``competence``, ``surprise``, ``intention`` (``stars.labels.robot_labels``),
walls, and the group ``"<family>/<i>"`` (one scenario instance) that splits are drawn by.

Label mix: by default every window draws a *focus* intent uniformly from the five actions and a
family that can express it; the pedestrians of that family's ``focus`` groups take the intent.
``--label-mix natural`` uses the families' own mixtures; ``--label-mix avoid=2,follow=1,...``
weights the focus draw.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenarios.catalogue import focus_weights, load_catalogue, select
from scenarios.robot_styles import apply_robot_style, draw_robot_style, load_robot_styles
from sim.summary import Summary, agrees
from sim.windows import (
    DEFAULT_RATE,
    DEFAULT_WINDOW,
    control_setup,
    focus_table,
    label_agreement,
    sample_episode,
    simulate_batch,
    simulate_window,
    to_scenario,
    window_of,
)
from stars.errors import UserError, whole_number
from stars.io import write_json_atomic
from stars.vocab import ACTIONS, BINARY, NODE_LABEL_CAUSE, NODE_LABEL_OBSERVED, ROBOT_LABELS

__all__ = [  # the window helpers live in sim.windows; importable from here as before
    "DEFAULT_RATE", "DEFAULT_WINDOW", "GenerateConfig", "GenerateResult", "Summary", "WindowSettings",
    "control_setup", "focus_table", "generate_store", "label_agreement", "parse_label_mix",
    "sample_episode", "simulate_batch", "simulate_window", "to_scenario",
]

DEFAULT_COUNT = 1000
BATCH_WINDOWS = 1024
"""Windows handed out together; those of one shape among them are simulated in lockstep
(with several workers, a run of fewer than ``workers x BATCH_WINDOWS`` windows is split evenly
among them, one batch each). The default mix spreads over about 25 shapes, so larger batches
pay less per window: 256 / 512 / 1024 gave 82-87 / 97-100 / 108 windows per CPU-second on 960
windows of the default mix (docs/simulator.md, "Measured")."""
MAX_WINDOW = 600.0
"""Longest window (s), the scenario files' own cap (``window.length``)."""
MAX_EPISODE = 3600.0
"""Longest simulated episode (s) with ``--windows-per-episode``: K windows ``--stride`` apart."""
MAX_AGREE_TRIES = 20
"""``--agree-only`` tries at most this many window indices per window asked for."""


@dataclass(frozen=True)
class GenerateConfig:
    """One ``stars generate`` run (the CLI's options; :func:`generate_store` takes it)."""

    out: str | Path
    """Output store (HDF5 file; a folder is refused)."""
    scenarios: str | tuple[str, ...] | None = None
    """Family names, comma-separated or a sequence; ``None``: the whole catalogue."""
    scenario_paths: str | Path | tuple[str | Path, ...] | None = None
    """Folders or files of ``*.toml`` families instead of the built-in catalogue."""
    extra_scenario_paths: str | Path | tuple[str | Path, ...] | None = None
    """Folders or files of ``*.toml`` families added to the catalogue (the built-in one, or
    ``scenario_paths``); a family name defined twice is an error naming both files."""
    count: int | None = None
    """Windows of the whole run (default 1000); an ``index_range`` must lie within it. With
    ``windows_per_episode`` K, ``ceil(count / K)`` episodes, the last one cut short."""
    windows_per_episode: int = 1
    """K consecutive windows cut from each simulated episode, written as one group."""
    stride: float | None = None
    """Seconds between the starts of an episode's windows, a positive multiple of the
    recording period (``None``: the window length; less than it: overlapping windows)."""
    seed: int = 0
    """Base seed (>= 0): window ``i`` draws from ``SeedSequence([seed, i])``."""
    rate: float | None = None
    """Recording rate in Hz (``None``: the families' own, 5 Hz built in)."""
    window: float | None = None
    """Window length in seconds, at most 600 (``None``: the families' own, 8 s built in)."""
    workers: int = 1
    """Worker processes; capped at the CPU count and at the number of windows."""
    label_mix: str | dict | tuple | None = "balanced"
    """``"balanced"``, ``"natural"``, ``"avoid=2,follow=1,..."`` or a ``{mode: weight}`` dict."""
    agree_only: bool = False
    """Keep only windows where every pedestrian's observed label equals its cause: the first
    ``count`` such window indices (at most ``MAX_AGREE_TRIES * count`` tried); not with
    ``index_range``."""
    agree_shard_limit: int | None = None
    """Internal (:mod:`sim.executors`): with ``agree_only`` and ``index_range``, keep the
    agreeing windows of the range, at most this many (0: all of them)."""
    index_range: str | tuple[int, int] | None = None
    """Only windows ``A..B-1`` (``"A:B"`` or a pair): a shard for ``stars merge``."""
    robot_label_noise: float = 0.0
    """Probability of flipping each robot label."""
    robot_style: str | Path = "varied"
    """``"varied"``: the robot's speed and style drawn per window from the built-in profiles
    (``scenarios/robot_styles.toml``); ``"family"``: each family's own ``[robot]`` ranges; or a
    style file of profiles."""
    split_fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    """Train, val and test shares (split by group, with the store's rule and ``seed``)."""
    stratify: str | None = None
    """Labels whose classes every split holds (``stars.splits``), e.g. ``competence`` or
    ``cause``; ``None``: the plain split by group. A whole run only (not with ``index_range``)."""
    progress: bool = True
    """Show a progress bar."""
    summary_file: bool = True
    """Also write ``<out>.summary.json``."""


@dataclass
class GenerateResult:
    """What :func:`generate_store` wrote."""

    path: Path
    """The store."""
    summary: Summary
    """Label counts and cause/observed agreement of the kept windows."""
    summary_path: Path | None
    """``<out>.summary.json``, if written."""
    index_range: tuple[int, int]
    """The windows ``A..B-1`` that were generated."""
    workers: int
    """Worker processes actually used."""


@dataclass(frozen=True)
class WindowSettings:
    """The resolved settings of a run: everything a window's bytes depend on, with the seed."""

    scenarios: tuple[str, ...]
    """Family names, in catalogue order."""
    scenario_paths: tuple[str, ...] | None = None
    """Where the families come from (``None``: the built-in catalogue)."""
    seed: int = 0
    rate: float = DEFAULT_RATE
    """Recording rate, Hz."""
    window: float = DEFAULT_WINDOW
    """Window length, seconds."""
    label_mix: tuple[tuple[str, float], ...] | None = tuple((m, 1.0) for m in ACTIONS)
    """Focus-intent weights; ``None`` = the families' own mode mixtures."""
    agree_only: bool = False
    """Drop windows where some pedestrian's observed label differs from its cause."""
    robot_label_noise: float = 0.0
    """Probability of flipping each robot label (mimics subjective ratings)."""
    pair_labels: bool = False
    """Some family has context (leaders, pedestrian yield targets, pauses): the store carries the
    behaviour model's pair labels and their observed counterparts (``sim.context``)."""
    robot_style: str = "varied"
    """``"varied"`` (the built-in profiles), ``"family"`` (the families' own) or a style file."""
    windows_per_episode: int = 1
    """K windows cut from each episode (one group)."""
    stride: float | None = None
    """Seconds between an episode's window starts (``None``: the window length)."""

    @property
    def steps(self) -> int:
        return int(round(self.window * self.rate))

    @property
    def stride_steps(self) -> int:
        """Recorded steps between an episode's window starts."""
        return self.steps if self.stride is None else int(round(self.stride * self.rate))

    @property
    def episode(self) -> float:
        """Seconds simulated per episode: K windows ``stride`` apart."""
        return (self.steps + (self.windows_per_episode - 1) * self.stride_steps) / self.rate


def parse_label_mix(text: str | dict | None) -> tuple[tuple[str, float], ...] | None:
    """``"balanced"`` / ``None`` -> equal weights; ``"natural"`` -> ``None``; ``"a=1,b=2"`` -> weights."""
    if text is None or text == "balanced":
        return tuple((m, 1.0) for m in ACTIONS)
    if text == "natural":
        return None
    if isinstance(text, dict):
        items = list(text.items())
    else:
        items = []
        for part in str(text).split(","):
            if "=" not in part:
                raise UserError(f"--label-mix: expected 'balanced', 'natural' or mode=weight,..., got {part!r}")
            k, v = part.split("=", 1)
            try:
                items.append((k.strip(), float(v)))
            except ValueError:
                raise UserError(f"--label-mix: weight of {k.strip()!r} is not a number: {v!r}") from None
    out = {}
    for k, v in items:
        if k not in ACTIONS:
            raise UserError(f"--label-mix: unknown intent {k!r}; known: {', '.join(ACTIONS)}")
        if not (math.isfinite(v) and v >= 0):
            raise UserError(f"--label-mix: weight of {k!r} must be >= 0, got {v}")
        out[k] = float(v)
    if sum(out.values()) <= 0:
        raise UserError("--label-mix: needs a positive weight")
    return tuple((m, out.get(m, 0.0)) for m in ACTIONS)


def pair_label_vocabs() -> dict[str, tuple[str, ...]]:
    """The pair labels of a store with context families: the behaviour model's (``same_group``,
    ``follows``, ``yields_to``) and the observed ones (``observed_<name>``), each ("no", "yes")."""
    from stars.pair_labels import PAIR_LABELS

    return {**PAIR_LABELS, **{f"observed_{k}": v for k, v in PAIR_LABELS.items()}}


def has_context(families) -> bool:
    """Is some family a context family (:attr:`scenarios.catalogue.Family.has_context`)?"""
    return any(f.has_context for f in families)


def dataset_info(cfg: WindowSettings):
    from sim.rollout import ROBOT_ATTR_DIM
    from stars.record import DatasetInfo

    return DatasetInfo(
        name="synthetic", agent_types=("robot", "human"), node_attr_dim=ROBOT_ATTR_DIM,
        has_attributes={"robot": True, "human": False},
        node_label_vocabs={NODE_LABEL_CAUSE: ACTIONS, NODE_LABEL_OBSERVED: ACTIONS},
        graph_label_vocabs={k: BINARY for k in ROBOT_LABELS},
        pair_label_vocabs=pair_label_vocabs() if cfg.pair_labels else {},
        rate=cfg.rate, window_steps=cfg.steps,
        attrs={"source": "stars generate", "seed": cfg.seed, "scenarios": list(cfg.scenarios),
               "label_mix": None if cfg.label_mix is None else dict(cfg.label_mix),
               "agree_only": cfg.agree_only, "robot_label_noise": cfg.robot_label_noise,
               "robot_attributes": "occupancy 16x32 (lateral rows -4..4 m, forward cols -8..8 m, "
                                   "0.5 m) + goal trajectory 40x2 in the robot frame",
               **({} if cfg.robot_style == "family" else {"robot_style": cfg.robot_style}),
               **({"windows_per_episode": cfg.windows_per_episode, "stride": cfg.stride_steps / cfg.rate}
                  if cfg.windows_per_episode > 1 else {})},
    )


class _Worker:
    """Makes window ``i`` (picklable; each process loads the catalogue once)."""

    def __init__(self, cfg: WindowSettings):
        self.cfg = cfg
        self._families = None
        self._info = None
        self._focus_weights = None
        self._robot_styles = None

    def families(self):
        if self._families is None:
            cat = load_catalogue(list(self.cfg.scenario_paths) if self.cfg.scenario_paths else None)
            self._families = select(cat, list(self.cfg.scenarios))
        return self._families

    def focus_weights(self) -> dict[str, float]:
        if self._focus_weights is None:
            self._focus_weights = focus_weights(self.families(), dict(self.cfg.label_mix))
        return self._focus_weights

    def robot_styles(self):
        if self._robot_styles is None:
            rs = self.cfg.robot_style
            self._robot_styles = load_robot_styles(None if rs == "varied" else rs)
        return self._robot_styles

    def _episode(self, i: int):
        """``(rng, family, focus, spec, robot style)`` of window ``i``: every draw before its rollout."""
        cfg = self.cfg
        fams = self.families()
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, i]))
        focus, weights = None, None
        if cfg.label_mix is None:
            k = int(rng.integers(len(fams)))
        else:
            table = focus_table(fams)
            names = [m for m, w in cfg.label_mix if w > 0 and table[m]]
            # a focus intent's windows carry different numbers of its pedestrians (one follower,
            # several crossers, background crowds): draw focus intents with weights that make
            # the expected label counts follow the mix, counting every pedestrian
            fw = self.focus_weights()
            w = np.array([fw[m] for m in names])
            if w.sum() <= 0:
                w = np.ones(len(names))
            focus = names[int(rng.choice(len(names), p=w / w.sum()))]
            k = _pick_family(rng, [fams[j] for j in table[focus]], table[focus])
            weights = dict(cfg.label_mix)
        fam = fams[k]
        spec, style = sample_episode(fam, rng, focus, weights), None
        styles = self.robot_styles() if cfg.robot_style != "family" else ()
        if fam.robot_styles is not None and cfg.robot_style == "varied":  # the built-in profiles
            # the family allows (a style file of the user's own applies to every family)
            styles = tuple(s for s in styles if s.name in fam.robot_styles)
        if styles:  # from its own stream, so that no draw of the family's moves
            style, values = draw_robot_style(styles, np.random.default_rng(np.random.SeedSequence([cfg.seed, i, 1])))
            spec = apply_robot_style(spec, values)
        return rng, fam, focus, spec, style

    def __call__(self, i: int):
        return self.batch([i])[0]

    def batch(self, indices) -> list[tuple[int, object]]:
        """``(i, Scenario)`` for each window ``i`` (``None`` for a later window of an episode in
        which no step sees the robot and a pedestrian together); the episodes of one shape are simulated in
        lockstep (the bytes of a window do not depend on its batch).

        Window ``i`` is window ``k = i % K`` of episode ``e = i // K`` (K windows per
        episode; K = 1: episode ``i``). Episode ``e`` draws from ``SeedSequence([seed, e])``;
        window 0's label noise continues that stream, window ``k > 0``'s draws from
        ``SeedSequence([seed, e, 2, k])`` (``[seed, e, 1]`` is the robot style's), so a window's bytes do not depend on which other
        windows of its episode a batch or shard makes."""
        cfg = self.cfg
        k_per = cfg.windows_per_episode
        episodes = sorted({int(i) // k_per for i in indices})
        eps = dict(zip(episodes, (self._episode(e) for e in episodes), strict=True))
        ros = dict(zip(episodes, simulate_batch([eps[e][3] for e in episodes], cfg.rate, cfg.episode),
                       strict=True))
        out = []
        for i in indices:
            e, k = divmod(int(i), k_per)
            rng, fam, focus, _, style = eps[e]
            ro = window_of(ros[e], k * cfg.stride_steps, cfg.steps)
            if k_per > 1 and not (ro.valid.sum(axis=0) >= 2).any():
                out.append((int(i), None))  # everyone but the robot has left: no window to write
                continue
            meta = {"family": fam.name, "index": int(i), "seed": int(cfg.seed),
                    "focus": focus, "layout": fam.layout.name, "style": ro.spec.style}
            if style is not None:
                meta["robot_style"] = style
            if k_per > 1:
                meta.update(episode=e, window=k)
                if k > 0:
                    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, e, 2, k]))
            sc = to_scenario(ro, f"{fam.name}/{e}", meta, rng, cfg.robot_label_noise,
                             t0=k * cfg.stride_steps / cfg.rate)
            # checked here, in the worker, rather than where the parent writes it (which
            # writes alone while the workers wait: with 2 workers the check cost 0.1 ms a window of
            # the parent's serial 0.6)
            sc.validate(self.info(), where=f"window {i}")
            out.append((int(i), sc))
        return out

    def info(self):
        """The store's :class:`stars.record.DatasetInfo`, which every window is checked against."""
        if self._info is None:
            self._info = dataset_info(self.cfg)
        return self._info


def _pick_family(rng: np.random.Generator, families, indices: list[int]) -> int:
    """One of ``indices`` (the families that can express the focus), in proportion to the
    families' ``weight``; uniformly, with the draw of old, when the weights are equal."""
    w = np.array([f.weight for f in families], float)
    if np.all(w == w[0]) or w.sum() <= 0:
        return indices[int(rng.integers(len(indices)))]
    return indices[int(rng.choice(len(indices), p=w / w.sum()))]


def parse_index_range(text: str | None, count: int) -> tuple[int, int]:
    if text is None:
        return 0, count
    try:
        a, b = (int(x) for x in str(text).split(":"))
    except ValueError:
        raise UserError(f"--index-range: expected A:B (whole numbers), got {text!r}") from None
    if not 0 <= a < b:
        raise UserError(f"--index-range: need 0 <= A < B, got {text!r}")
    return a, b


def _whole(name: str, v, lo: int) -> int:
    return whole_number(f"--{name}", v, lo)


def usable_cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def plan_workers(asked: int, windows: int) -> int:
    """Worker processes for ``windows`` windows: at most the CPUs (with a warning) and the windows."""
    cpus = usable_cpus()
    if asked > cpus:
        print(f"warning: --workers {asked}: this machine has {cpus} CPUs; using {cpus}", file=sys.stderr)
    return max(1, min(asked, cpus, windows))


def catalogue_paths(replace=None, add=None) -> list | None:
    """The files and folders of the catalogue: ``replace`` (``None``: the built-in one) and
    then ``add`` (``None`` for both: the built-in catalogue, as ``load_catalogue(None)``)."""
    from scenarios.catalogue import FAMILIES_DIR

    replace, add = _as_paths(replace), _as_paths(add)
    if add is None:
        return None if replace is None else list(replace)
    return list(replace if replace is not None else (FAMILIES_DIR,)) + list(add)


def _as_paths(v) -> tuple | None:
    if v is None:
        return None
    return (v,) if isinstance(v, str | Path) else tuple(v)


def _stride(stride, rate: float, steps: int) -> int:
    """Recorded steps between window starts for ``--stride`` seconds (``None``: ``steps``)."""
    if stride is None:
        return steps
    if isinstance(stride, bool) or not isinstance(stride, int | float) or not math.isfinite(stride) or stride <= 0:
        raise UserError(f"--stride: expected a positive number of seconds, got {stride!r}")
    k = stride * rate
    if abs(k - round(k)) > 1e-6 or round(k) < 1:
        raise UserError(f"--stride: {stride} s at {rate:g} Hz is not a whole number of recording steps "
                        f"(a positive multiple of {1 / rate:g} s)")
    return int(round(k))


def episode_chunks(a: int, b: int, size: int, per_episode: int):
    """Window indices ``a..b-1`` in lists of about ``size``, cut at episode boundaries
    (multiples of ``per_episode``) so an episode is simulated once."""
    episodes = max(1, size // per_episode)
    k = a
    while k < b:
        nxt = min(b, (k // per_episode + episodes) * per_episode)
        yield list(range(k, nxt))
        k = nxt


AGREE_SHARD_ERROR = ("--agree-only: keeps the first --count agreeing windows of a whole run, which a shard "
                     "(--index-range) cannot know; run it whole (--executor ray shards it itself)")


def agree_shortfall(summary: Summary, count: int) -> UserError:
    """The error of an ``--agree-only`` run that found fewer than ``count`` agreeing windows."""
    return UserError(f"--agree-only: only {summary.windows} of {count} windows agreed in {summary.tried} tries "
                     f"({MAX_AGREE_TRIES} per window asked for); pedestrians whose observed label differed, "
                     f"by family/cause: {summary.disagreeing()}")


def _no_window(summary: Summary) -> UserError:
    err = UserError("generate: no window was kept (every window disagreed under --agree-only, "
                    "or saw no pedestrian beside the robot)")
    err.summary = summary  # a shard of a sharded run hands its counts on (sim.executors)
    return err


def generate_store(cfg: GenerateConfig) -> GenerateResult:
    """Generate windows ``cfg.index_range`` (default ``0:count``) into the store ``cfg.out``.

    ``rate``/``window`` default to the selected families' own settings (5 Hz, 8 s for the
    built-in catalogue). Splits are by group (scenario instance, or episode with
    ``windows_per_episode``) with the store's exact rule and ``seed``. A summary (label counts,
    agreement, per family too) goes to ``<out>.summary.json``. With ``agree_only`` the store
    holds the first ``count`` agreeing window indices.
    """
    from stars.store import write_store

    count = None if cfg.count is None else _whole("count", cfg.count, 1)
    seed = _whole("seed", cfg.seed, 0)
    workers = _whole("workers", cfg.workers, 1)
    per_episode = _whole("windows-per-episode", cfg.windows_per_episode, 1)
    noise = cfg.robot_label_noise
    if not 0.0 <= noise <= 1.0:
        raise UserError(f"--robot-label-noise: expected a probability in [0, 1], got {noise}")
    paths = catalogue_paths(cfg.scenario_paths, cfg.extra_scenario_paths)
    cat = load_catalogue(paths)
    fams = select(cat, cfg.scenarios if isinstance(cfg.scenarios, str | None) else list(cfg.scenarios))
    rate, window = cfg.rate, cfg.window
    if rate is None:
        rates = {f.rate for f in fams}
        if len(rates) > 1:
            raise UserError(f"--rate: the selected families differ ({sorted(rates)} Hz); give --rate")
        rate = rates.pop()
    if window is None:
        wins = {f.window for f in fams}
        if len(wins) > 1:
            raise UserError(f"--window: the selected families differ ({sorted(wins)} s); give --window")
        window = wins.pop()
    if isinstance(window, int | float) and window > MAX_WINDOW:
        raise UserError(f"--window: at most {MAX_WINDOW:g} s (the scenario files' cap), got {window}")
    _, _, steps, _ = control_setup(rate, window)
    robot_style = str(cfg.robot_style)
    if robot_style not in ("varied", "family") and not Path(robot_style).is_file():
        raise UserError(f"--robot-style: expected 'varied', 'family' or a TOML file of profiles, "
                        f"got {robot_style!r} (no such file)")
    if robot_style != "family":  # bad files fail here, once
        known = {st.name for st in load_robot_styles(None if robot_style == "varied" else robot_style)}
        for f in fams if robot_style == "varied" else ():
            unknown = sorted(set(f.robot_styles or ()) - known)
            if unknown:
                raise UserError(f"{f.path}: robot_styles: unknown profile {unknown[0]!r} "
                                f"(profiles: {', '.join(sorted(known))})")
    stride_steps = _stride(cfg.stride, float(rate), steps)
    stride = None if per_episode == 1 or stride_steps == steps else stride_steps / float(rate)
    episode = (steps + (per_episode - 1) * stride_steps) / float(rate)
    if episode > MAX_EPISODE:
        raise UserError(f"--windows-per-episode: {per_episode} windows of {window:g} s, {stride_steps / rate:g} s "
                        f"apart, need a {episode:g} s episode (at most {MAX_EPISODE:g} s)")
    mix = parse_label_mix(cfg.label_mix) if not isinstance(cfg.label_mix, tuple) else cfg.label_mix
    if mix is not None:
        table = focus_table(fams)
        if not any(w > 0 and table[m] for m, w in mix):
            raise UserError("--label-mix: none of the selected families can express the requested intents")
    ir = cfg.index_range
    shard_limit = cfg.agree_shard_limit
    if cfg.agree_only and ir is not None and shard_limit is None:
        raise UserError(AGREE_SHARD_ERROR)
    a, b = ir if isinstance(ir, tuple) else parse_index_range(ir, DEFAULT_COUNT if count is None else count)
    if count is not None and ir is not None and b > count and shard_limit is None:  # agree shards go on
        raise UserError(f"--index-range: {a}:{b} reaches past --count {count} (a shard lies within 0:count)")
    target, stop = b - a, b  # windows to keep; indices to try
    if cfg.agree_only and ir is None:
        stop = a + MAX_AGREE_TRIES * target
    elif cfg.agree_only and shard_limit:
        target = min(target, _whole("agree-shard-limit", shard_limit, 0))
    settings = WindowSettings(
        scenarios=tuple(f.name for f in fams),
        scenario_paths=None if paths is None else tuple(str(p) for p in paths),
        seed=seed, rate=float(rate), window=float(window), label_mix=mix,
        agree_only=bool(cfg.agree_only), robot_label_noise=float(noise), pair_labels=has_context(fams),
        robot_style=robot_style, windows_per_episode=per_episode, stride=stride)
    info = dataset_info(settings)
    summary = Summary()
    worker = _Worker(settings)
    worker._info = info
    out = Path(cfg.out)
    if out.exists() and out.is_dir():
        raise UserError(f"--out: {out} is a folder; give a file name such as {out / 'synthetic.h5'}")
    workers = plan_workers(workers, target)
    strat = None
    if cfg.stratify not in (None, "", "none"):
        from stars.splits import Stratifier, resolve_labels

        if cfg.index_range is not None:
            raise UserError("--stratify: splits a whole run; a shard (--index-range) cannot know the other "
                            "shards' classes (stratify after merging instead)")
        strat = Stratifier(info, resolve_labels(info, cfg.stratify), cfg.split_fractions, seed)

    def windows(batches):
        # in index order; under --agree-only the first `target` agreeing windows, and the
        # windows after the last kept one are neither kept nor counted
        for batch in batches:
            for _, sc in batch:
                if cfg.agree_only and summary.windows >= target:
                    return
                if sc is None:
                    summary.empty += 1
                    summary.tried += 1
                    continue
                if cfg.agree_only and not agrees(sc):
                    summary.drop(sc)
                    continue
                summary.add(sc)
                yield sc
        if cfg.agree_only and summary.windows < target and shard_limit is None:
            raise agree_shortfall(summary, target)
        if summary.windows == 0:
            raise _no_window(summary)

    # windows go out in batches (those of one shape are simulated in lockstep, so a batch
    # pays less per window the larger it is); several workers share the windows out evenly,
    # in batches as large as that allows (smaller batches, to keep the parent writing while
    # they compute, cost the workers more CPU than the parent's writing takes)
    size = BATCH_WINDOWS if workers == 1 else min(BATCH_WINDOWS, -(-target // workers))
    chunks = episode_chunks(a, stop, size, per_episode)
    pool = None
    try:
        if workers > 1:
            import multiprocessing as mp

            worker._families = fams  # loaded already: forked workers inherit them
            ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
            if ctx.get_start_method() == "fork":
                _preload(worker)
            pool = ctx.Pool(workers, initializer=_worker_init, initargs=(os.getpid(), worker))
            results = _in_order(pool, chunks, ahead=2 * workers + 1)
        else:
            results = map(worker.batch, chunks)
        # every window was validated where it was made (_Worker.batch)
        if strat is None:
            path = write_store(out, info, windows(results), split_fractions=cfg.split_fractions, seed=seed,
                               validate=False, progress=cfg.progress, total=target)
        else:
            path = write_store(out, info, strat.watch(windows(results)), splits=strat.splits,
                               validate=False, progress=cfg.progress, total=target)
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()
    if summary.windows == 0:
        raise _no_window(summary)
    tried = (a, a + summary.tried)
    summary_path = None
    if cfg.summary_file:
        summary_path = Path(str(path) + ".summary.json")
        _write_json(summary_path, dict(summary.to_dict(), index_range=list(tried), seed=seed))
    return GenerateResult(path=Path(path), summary=summary, summary_path=summary_path,
                          index_range=tried, workers=workers)


def _in_order(pool, chunks, ahead: int):
    """``pool``'s batches of ``chunks`` in order, at most ``ahead`` in flight (so a consumer
    that stops early, as ``--agree-only`` does, leaves the rest of ``chunks`` unmade)."""
    from collections import deque

    pending = deque()
    for chunk in chunks:
        pending.append(pool.apply_async(_run_batch, (chunk,)))
        if len(pending) >= ahead:
            yield pending.popleft().get()
    while pending:
        yield pending.popleft().get()


def _preload(worker: _Worker):
    """What every worker would otherwise import and build on its first batch (the physics and
    k-d tree libraries: about 0.5 CPU-s each; the focus weights, the robot styles), done
    once in the parent so that forked workers inherit it."""
    import pymunk  # noqa: F401
    import scipy.spatial  # noqa: F401

    import sim.world  # noqa: F401

    if worker.cfg.label_mix is not None:
        worker.focus_weights()
    if worker.cfg.robot_style != "family":
        worker.robot_styles()


_PROCESS_WORKER: _Worker | None = None
"""The window maker of a worker process (set once, when the process starts)."""


def _worker_init(parent: int, worker: _Worker):
    """A worker leaves Ctrl-C to the parent (which stops it and discards the partial file),
    dies with the parent, however the parent ends, and keeps one window maker."""
    import signal

    global _PROCESS_WORKER
    _PROCESS_WORKER = worker
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            pr_set_pdeathsig = 1
            ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent died before the line above took effect
        os._exit(1)


def _run_batch(indices):
    return _PROCESS_WORKER.batch(indices)


def _write_json(path: Path, obj):
    write_json_atomic(path, obj, indent=1, sort_keys=True)


# ----------------------------------------------------------------------------- CLI

def add_arguments(parser) -> None:
    parser.add_argument("--out", required=True, help="output store (HDF5), e.g. out/synthetic.h5")
    parser.add_argument("--scenarios", default=None,
                        help="comma-separated family names (default: the whole catalogue; see `stars scenarios`)")
    parser.add_argument("--scenarios-dir", action="append", default=None, metavar="PATH",
                        help="folder of *.toml families or one file, added to the catalogue (repeatable; a family "
                             "name that is already defined is an error naming both files)")
    parser.add_argument("--scenarios-only-dir", action="append", default=None, metavar="PATH",
                        help="folder of *.toml families or one file, instead of the built-in catalogue (repeatable)")
    parser.add_argument("--count", default=None,
                        help="number of windows written (default 1000), whatever --windows-per-episode: "
                             "ceil(count / K) episodes, the last one cut short; with --index-range, the run "
                             "the shard belongs to; with --agree-only, the agreeing windows kept")
    parser.add_argument("--windows-per-episode", default="1", metavar="K",
                        help="K consecutive windows cut from each simulated episode, one group (so one split), "
                             "t0 = each window's start (default 1)")
    parser.add_argument("--stride", default=None, metavar="S",
                        help="seconds between the starts of an episode's windows, a multiple of 1/rate; less "
                             "than --window overlaps them (default: the window length)")
    parser.add_argument("--seed", default="0", help="base seed >= 0; window i uses SeedSequence([seed, i]) (default 0)")
    parser.add_argument("--rate", default=None, help="recording rate in Hz, dividing 20 (default: the families', 5)")
    parser.add_argument("--window", default=None,
                        help="window length in seconds, at most 600 (default: the families', 8)")
    parser.add_argument("--workers", default="1",
                        help="worker processes, at most the CPU count (default 1; output bytes do not depend on it)")
    parser.add_argument("--label-mix", default="balanced",
                        help="'balanced' (default: focus intent uniform over the five), 'natural' "
                             "(families' own mixtures) or weights such as avoid=2,follow=1,yield=1")
    parser.add_argument("--index-range", default=None, metavar="A:B",
                        help="generate only windows A..B-1 (a shard; merge shards with `stars merge`; any A, B: "
                             "with --windows-per-episode a shard simulates the episodes its windows come from)")
    parser.add_argument("--agree-only", action="store_true",
                        help="keep only windows where every pedestrian's observed label equals its cause: the "
                             f"first --count such windows, trying at most {MAX_AGREE_TRIES} x count (not with "
                             "--index-range)")
    parser.add_argument("--robot-label-noise", default="0.0", help="probability of flipping each robot label (default 0)")
    parser.add_argument("--robot-style", default="varied", metavar="varied|family|FILE",
                        help="'varied' (default: the robot's speed and style drawn per window from the "
                             "profiles of scenarios/robot_styles.toml), 'family' (each family's own robot "
                             "ranges) or a TOML file of profiles")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--stratify", metavar="LABEL", default=None,
                        help="labels whose classes every split holds, e.g. competence or cause "
                             "(stars.splits; a whole run, not with --index-range)")
    parser.add_argument("--force", action="store_true",
                        help="replace an existing --out store (only a store stars wrote) (default: off)")
    parser.add_argument("--executor", choices=("local", "ray"), default="local",
                        help="'local' (default: this machine, --workers processes) or 'ray': index-range "
                             "shards on a Ray cluster, merged; same bytes (the ray extra; see sim.executors)")
    parser.add_argument("--address", default=None,
                        help="Ray cluster address for --executor ray (default: RAY_ADDRESS, else a local Ray instance)")


def _int(name, v) -> int:
    try:
        return int(v)
    except (TypeError, ValueError):
        raise UserError(f"--{name}: expected a whole number, got {v!r}") from None


def _float(name, v) -> float | None:
    if v is None:
        return None
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise UserError(f"--{name}: expected a number, got {v!r}") from None
    if not math.isfinite(x):
        raise UserError(f"--{name}: expected a finite number, got {v!r}")
    return x


def run(args) -> int:
    from stars.outdir import check_output_file

    check_output_file(args.out, args.force)
    gen = generate_store
    if args.executor != "local" or args.address is not None:
        from sim.executors import executor_generate

        gen = executor_generate(args.executor, args.address)
    cfg = GenerateConfig(
        out=args.out, scenarios=args.scenarios,
        count=None if args.count is None else _int("count", args.count), seed=_int("seed", args.seed),
        rate=_float("rate", args.rate), window=_float("window", args.window),
        workers=_int("workers", args.workers), label_mix=args.label_mix, agree_only=args.agree_only,
        index_range=args.index_range, progress=not args.no_progress,
        scenario_paths=None if args.scenarios_only_dir is None else tuple(args.scenarios_only_dir),
        extra_scenario_paths=None if args.scenarios_dir is None else tuple(args.scenarios_dir),
        windows_per_episode=_int("windows-per-episode", args.windows_per_episode),
        stride=_float("stride", args.stride),
        robot_label_noise=_float("robot-label-noise", args.robot_label_noise), stratify=args.stratify,
        robot_style=args.robot_style,
    )
    res = gen(cfg)
    for line in res.summary.low_agreement():  # one line per family and class
        print(line, file=sys.stderr)
    if res.summary.empty:
        print(f"warning: {res.summary.empty} later windows of an episode saw no pedestrian beside the robot "
              "(all had left) and were not written; a shorter --stride or fewer --windows-per-episode "
              "avoids them", file=sys.stderr)
    if cfg.index_range is None:  # one line per label and split that lacks a class
        from stars.splits import resolve_labels, warn_split_gaps
        from stars.store import Store

        with Store(res.path) as st:
            stratified = resolve_labels(st.info, cfg.stratify) if cfg.stratify else ()
        warn_split_gaps(res.path, stratified, cfg.split_fractions)
    print(res.summary.text())
    print(f"wrote {res.path} ({res.summary.windows} windows) and {res.summary_path}", file=sys.stdout)
    return 0
