"""Progress of long verbs: a tqdm bar on a terminal, plain lines in a log, nothing when off.

A tqdm bar redraws itself with carriage returns; sent to a file or a pipe (a cluster log, ``2> log``)
every redraw stays in the file. So :func:`progress` looks at the stream:

- a terminal (``isatty()``): a tqdm bar, as before;
- anything else: :class:`LineProgress`, which writes one plain line (``desc: 120/400 batch (30%),
  31 s, 3.9 batch/s, loss=0.12``) every :data:`LINE_INTERVAL_S` seconds and a closing line if it
  wrote any; a task shorter than the interval writes nothing. Never a carriage return.
- ``enabled=False`` (``--no-progress``): a silent stand-in with the same methods.

Every verb that shows progress goes through here (``stars pretrain``, ``stars encode``,
``stars view``; the edge-scaler fit of :mod:`stars.batch`).
"""

from __future__ import annotations

import sys
import time

LINE_INTERVAL_S = 30.0
"""Seconds between two progress lines when the stream is not a terminal."""


def is_terminal(stream) -> bool:
    """Whether ``stream`` is an interactive terminal (a closed or odd stream is not)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


class _Bar:
    """The methods the verbs call on a bar (the subset of tqdm's they use)."""

    def __init__(self, iterable=None, total=None):
        self.iterable = iterable
        if total is None and iterable is not None:
            try:
                total = len(iterable)
            except TypeError:
                total = None
        self.total = total
        self.n = 0
        self.postfix = ""

    def __iter__(self):
        try:
            for x in self.iterable:
                yield x
                self.update(1)
        finally:
            self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def update(self, n: int = 1) -> None:
        self.n += n

    def set_postfix(self, ordered_dict=None, refresh: bool = True, **kwargs) -> None:
        items = dict(ordered_dict or {}, **kwargs)
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        self.postfix = str(s)

    def set_description(self, desc: str | None = None, refresh: bool = True) -> None:
        self.desc = desc or ""

    def close(self) -> None:
        pass


class Silent(_Bar):
    """``--no-progress``: counts, writes nothing."""


class LineProgress(_Bar):
    """Plain progress lines, at most one per ``interval`` seconds, for logs and pipes."""

    def __init__(self, iterable=None, total=None, desc: str = "", unit: str = "it", stream=None,
                 interval: float | None = None, clock=time.monotonic):
        super().__init__(iterable, total)
        self.desc, self.unit = desc, unit
        self.stream = sys.stderr if stream is None else stream
        self.interval = LINE_INTERVAL_S if interval is None else float(interval)
        self.clock = clock
        self.start = self.last = clock()
        self.lines = 0
        self.closed = False

    def line(self) -> str:
        took = self.clock() - self.start
        done = f"{self.n}/{self.total}" if self.total else f"{self.n}"
        pct = f" ({100.0 * self.n / self.total:.0f}%)" if self.total else ""
        rate = f", {self.n / took:.3g} {self.unit}/s" if took > 0 and self.n else ""
        post = f", {self.postfix}" if self.postfix else ""
        head = f"{self.desc}: " if self.desc else ""
        return f"{head}{done} {self.unit}{pct}, {took:.0f} s{rate}{post}"

    def _write(self) -> None:
        try:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
        except (OSError, ValueError):  # a closed log must not stop the work
            pass
        self.lines += 1
        self.last = self.clock()

    def update(self, n: int = 1) -> None:
        self.n += n
        if self.clock() - self.last >= self.interval:
            self._write()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self.lines:  # the last line says where it ended
            self._write()


_SILENCED = [0]


class silenced:
    """``with silenced():`` every bar made inside is :class:`Silent` (a verb's ``--no-progress``
    reaching library code that shows its own bars, e.g. the store writer)."""

    def __enter__(self):
        _SILENCED[0] += 1
        return self

    def __exit__(self, *exc):
        _SILENCED[0] -= 1
        return False


def progress(iterable=None, *, total: int | None = None, desc: str = "", unit: str = "it",
             enabled: bool = True, stream=None, leave: bool = False, interval: float | None = None):
    """A progress bar over ``iterable`` (or updated by hand), written to ``stream`` (stderr).

    A tqdm bar on a terminal, :class:`LineProgress` elsewhere, :class:`Silent` when not
    ``enabled``. The result iterates, and has ``update``, ``set_postfix``, ``close`` and is a
    context manager.
    """
    stream = sys.stderr if stream is None else stream
    if not enabled or _SILENCED[0]:
        return Silent(iterable, total)
    if is_terminal(stream):
        from tqdm import tqdm

        return tqdm(iterable, total=total, desc=desc or None, unit=unit, leave=leave, file=stream)
    return LineProgress(iterable, total, desc, unit, stream, interval)
