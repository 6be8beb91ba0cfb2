"""Executors for ``stars generate``: index-range shards made elsewhere, merged byte-identically.

Window ``i`` depends only on ``(seed, i)`` and the settings, and :func:`stars.store.merge_stores`
joins shards into the file one run writes. So a run over windows ``A..B-1`` is cut into
contiguous index ranges, each range is made by a *shard task* wherever an executor runs it,
and the driver merges the shards in index order and sums their summaries: the store and its
``.summary.json`` are the bytes a local run writes.

The parts, each small and replaceable:

- :class:`GenerateShard` -- the shard task: ``task(a, b) -> (store bytes | None, Summary)``.
  It is the one place that calls :func:`sim.generate.generate_store`; an executor never sees
  the generator's signature.
- an *executor*: anything with ``map_unordered(fn, items)`` yielding ``(position, fn(*item))``
  as results arrive, used as a context manager. :class:`SerialExecutor` runs in this process
  (the reference); :class:`RayExecutor` runs one Ray task per range on a cluster.
- :func:`generate_sharded` -- ranges, the executor, the merge, the summary file.

Shards travel back as bytes through the executor (Ray's object store), so the cluster's nodes
need no shared file system. They do need the same code and libraries as the driver (numpy,
pymunk, h5py versions decide the bytes): :class:`RayExecutor` ships the ``sim``, ``stars`` and
``scenarios`` packages with the job (Ray ``runtime_env`` ``py_modules``); the rest must be
installed on the nodes. A ``--scenarios-dir`` must be readable at the same path on every node.
"""

from __future__ import annotations

import logging
import math
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from stars.errors import UserError
from stars.io import write_json_atomic

EXECUTORS = ("local", "ray")
EMPTY_SHARD = "generate: no window was kept"
"""Start of generate_store's error for a run that kept no window (a shard may legitimately)."""
SHARDS_PER_CPU = 4
"""Default shards per cluster CPU: enough to balance uneven windows, few enough to stay cheap."""


def split_range(a: int, b: int, shards: int, align: int = 1) -> list[tuple[int, int]]:
    """``[a, b)`` cut into ``shards`` contiguous ranges (as equal as whole numbers allow), the
    inner edges on multiples of ``align`` (an episode's windows: each episode in one shard)."""
    shards = max(1, min(int(shards), b - a))
    edges = [a + (b - a) * k // shards for k in range(shards + 1)]
    if align > 1:
        inner = [min(b, max(a, round(e / align) * align)) for e in edges[1:-1]]
        edges = sorted({a, b, *inner})
    return list(zip(edges[:-1], edges[1:], strict=True))


def merge_summaries(summaries: Iterable):
    """One :class:`sim.generate.Summary` holding the counts of all ``summaries``."""
    from sim.generate import Summary

    out = Summary()
    for s in summaries:
        out.merge(s)
    return out


class GenerateShard:
    """Shard task: windows ``a..b-1`` with ``generate_store``'s settings, as store bytes.

    ``settings`` are :class:`sim.generate.GenerateConfig`'s fields; the output path, index
    range, progress, workers and the summary file are the task's own.
    """

    OWN = ("out", "index_range", "progress", "workers", "summary_file", "agree_shard_limit")

    def __init__(self, settings: dict):
        self.settings = {k: v for k, v in settings.items() if k not in self.OWN}

    def __call__(self, a: int, b: int, limit: int = 0):
        """Windows ``a..b-1``; under ``--agree-only`` the agreeing ones, at most ``limit`` (0: all)."""
        import sim.generate as gen

        agree = {"agree_shard_limit": int(limit)} if self.settings.get("agree_only") else {}
        with tempfile.TemporaryDirectory(prefix="stars-shard-") as tmp:
            path = Path(tmp) / f"shard-{a}-{b}.h5"
            try:
                res = gen.generate_store(gen.GenerateConfig(out=path, index_range=(a, b), progress=False,
                                                            workers=1, summary_file=False, **agree,
                                                            **self.settings))
            except UserError as exc:
                # a shard whose windows all disagreed (--agree-only) is empty, not an error:
                # the store refuses to write no window, the generator to keep none
                if not (str(exc).startswith(EMPTY_SHARD) or str(exc) == f"{path}: no windows to write"):
                    raise
                empty = getattr(exc, "summary", None)
                if empty is None:
                    empty = gen.Summary()  # every window of the shard disagreed (--agree-only)
                    empty.dropped = empty.tried = b - a
                return None, empty
            return path.read_bytes(), res.summary


class SerialExecutor:
    """Runs every task here, in order (the reference executor)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def cpus(self) -> int:
        return 1

    def map_unordered(self, fn: Callable, items: list[tuple]) -> Iterator[tuple[int, object]]:
        for k, item in enumerate(items):
            yield k, fn(*item)


def _ray():
    try:
        import ray
    except ImportError:
        raise UserError("--executor ray: Ray is not installed; pip install 'stars-socialnav[ray]' "
                        "(or pip install ray)") from None
    return ray


class RayExecutor:
    """One Ray task (1 CPU) per item on a Ray cluster.

    Args:
        address: the cluster (``ray.init(address=...)``: ``"auto"``, ``"ray://host:10001"``,
            ...). ``None``: Ray's default, ``RAY_ADDRESS`` if set, else a local instance
            started for this run. When Ray is already initialised in this process, that
            session is used as it is (and left running).
        ship_code: send the ``sim``, ``stars`` and ``scenarios`` packages with the job.
    """

    def __init__(self, address: str | None = None, ship_code: bool = True):
        self.ray = _ray()
        self.address = address
        self.ship_code = ship_code
        self._started = False

    def __enter__(self):
        ray = self.ray
        if not ray.is_initialized():
            kw = {}
            if self.ship_code:
                import scenarios
                import sim
                import stars

                kw["runtime_env"] = {"py_modules": [Path(m.__file__).parent for m in (sim, stars, scenarios)]}
            try:
                # Ray's INFO lines (packaging, startup) would drown the run's own summary
                ray.init(address=self.address, include_dashboard=False, logging_level=logging.WARNING, **kw)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                raise UserError(f"--address: cannot reach a Ray cluster at {self.address!r}: {exc}") from None
            self._started = True
        return self

    def __exit__(self, *exc):
        if self._started:
            self.ray.shutdown()
            self._started = False
        return False

    def cpus(self) -> int:
        return max(1, int(self.ray.cluster_resources().get("CPU", 1)))

    def map_unordered(self, fn: Callable, items: list[tuple]) -> Iterator[tuple[int, object]]:
        ray = self.ray
        task = ray.remote(num_cpus=1)(_call)
        fn_ref = ray.put(fn)
        pending = {task.remote(fn_ref, *item): k for k, item in enumerate(items)}
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                ref = done[0]
                k = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    cause = getattr(exc, "cause", None)
                    if isinstance(cause, UserError):
                        raise UserError(str(cause)) from None
                    raise
                yield k, result
        finally:
            for ref in pending:  # an error or Ctrl-C: stop what is still running
                ray.cancel(ref, force=True)


def _call(fn, *args):
    return fn(*args)


def make_executor(name: str, address: str | None = None):
    """The executor called ``name``: ``"ray"``, or ``"local"`` (the sharded path in-process)."""
    if name == "ray":
        return RayExecutor(address)
    if address is not None:
        raise UserError(f"--address: only used with --executor ray (got --executor {name})")
    if name == "local":
        return SerialExecutor()
    raise UserError(f"--executor: expected one of {', '.join(EXECUTORS)}, got {name!r}")


def generate_sharded(out, executor, shards: int | None = None, **settings):
    """Windows ``index_range`` (default ``0:count``) made in shards by ``executor``, merged at ``out``.

    ``settings`` are :class:`sim.generate.GenerateConfig`'s fields. ``shards`` defaults to
    :data:`SHARDS_PER_CPU` per cluster CPU. Writes ``out`` and ``<out>.summary.json`` (unless
    ``summary_file=False``) exactly as a local run does and returns the same
    :class:`sim.generate.GenerateResult`. Nothing is written at ``out`` unless every shard succeeded.
    """
    import sim.generate as gen
    from stars.store import merge_stores

    count = settings.get("count")
    count = gen.DEFAULT_COUNT if count is None else count
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise UserError(f"--count: expected a whole number >= 1, got {count!r}")
    index_range = settings.get("index_range")
    a, b = index_range if isinstance(index_range, tuple) else gen.parse_index_range(index_range, count)
    out = Path(out)
    if out.is_dir():
        raise UserError(f"--out: {out} is a folder; give a file name such as {out / 'synthetic.h5'}")
    agree = bool(settings.get("agree_only"))
    if agree and index_range is not None:
        raise UserError(gen.AGREE_SHARD_ERROR)
    align = gen._whole("windows-per-episode", settings.get("windows_per_episode", 1), 1)
    task = GenerateShard(settings)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.shards-"))
    bar = None
    try:
        with executor:
            n_shards = shards if shards is not None else SHARDS_PER_CPU * executor.cpus()
            if settings.get("progress", True):
                from stars.progress import progress as progress_bar

                bar = progress_bar(total=b - a, desc=f"generating {out.name} in shards", unit="window")

            def made(items):
                """``[(range, shard file or None, Summary)]`` of ``items`` (a, b[, limit]), in order."""
                done = [None] * len(items)
                for k, (blob, summary) in executor.map_unordered(task, items):
                    path = None
                    if blob is not None:  # each shard goes to disk as it arrives
                        path = tmp / ("-".join(str(x) for x in items[k]) + ".h5")
                        path.write_bytes(blob)
                    done[k] = (items[k], path, summary)
                    if bar is not None:
                        bar.update(min(summary.windows, bar.total - bar.n) if agree else items[k][1] - items[k][0])
                return done

            # --agree-only: rounds of further indices until count windows agree, then the
            # shard holding the count-th made again keeping only as many as are missing
            parts, lo, span = [], a, b - a
            last = a + gen.MAX_AGREE_TRIES * count if agree else b
            while True:
                hi = min(last, lo + span)
                parts += made(split_range(lo, hi, n_shards, align))
                lo, kept = hi, sum(p[2].windows for p in parts)
                if not agree or kept >= count or lo >= last:
                    break
                span = max(align, math.ceil((count - kept) * (lo - a) / max(kept, 1) * 1.1))
            summary = merge_summaries(p[2] for p in parts)
            if agree and summary.windows < count:
                raise gen.agree_shortfall(summary, count)
            if summary.windows == 0:
                raise UserError(f"{EMPTY_SHARD} (every window disagreed under --agree-only)")
            if agree:
                j, before = 0, 0
                while before + parts[j][2].windows < count:
                    before += parts[j][2].windows
                    j += 1
                (ja, jb), _, s = parts[j]
                parts = parts[:j] + (made([(ja, jb, count - before)]) if before + s.windows > count else [parts[j]])
                summary = merge_summaries(p[2] for p in parts)
        path = merge_stores([p[1] for p in parts if p[1] is not None], out)
    finally:
        if bar is not None:
            bar.close()
        shutil.rmtree(tmp, ignore_errors=True)  # the shard files, which this run wrote
    tried = (a, a + summary.tried)
    if settings.get("summary_file", True):
        write_json_atomic(Path(str(path) + ".summary.json"),
                          dict(summary.to_dict(), index_range=list(tried), seed=int(settings.get("seed", 0))),
                          indent=1, sort_keys=True)
    summary_path = Path(str(path) + ".summary.json") if settings.get("summary_file", True) else None
    return gen.GenerateResult(path=Path(path), summary=summary, summary_path=summary_path, index_range=tried,
                              workers=1)


def executor_generate(name: str, address: str | None = None) -> Callable:
    """A stand-in for ``generate_store(cfg)`` that runs on the executor ``name``."""
    import dataclasses

    executor = make_executor(name, address)

    def generate(cfg):
        fields = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
        return generate_sharded(fields.pop("out"), executor, **fields)

    return generate

