"""Progress of long runs (training steps, evaluation episodes, outer rounds) on stderr.

``progress(total, desc, unit)`` returns an object with ``update(n)`` and ``close()``: a tqdm bar (rate and ETA)
when stderr is a terminal, else :class:`IntervalLog`, which prints one plain line per interval, e.g.
``[train] 12000/40000 steps (30%), 38 steps/s, ETA 12m``, so that a log file stays readable. Neither touches an
RNG nor stdout, so no result, log file or seed depends on it.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Callable, Optional, TextIO


def format_eta(seconds: float) -> str:
    """``45s``, ``12m``, ``3h05m``; ``?`` when unknown (no rate yet)."""
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return "?"
    s = int(round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


def format_rate(rate: float, unit: str) -> str:
    """``38 steps/s``; below one per second three significant digits (``0.125 episodes/s``)."""
    if rate >= 1:
        return f"{rate:.0f} {unit}/s"
    return f"{rate:.3g} {unit}/s"


def _check(total, desc, unit, interval_s, interval_frac) -> None:
    if not (isinstance(total, int) and not isinstance(total, bool) and total >= 1):
        raise ValueError(f"progress: total must be an int >= 1, got {total!r}")
    for name, v in (("desc", desc), ("unit", unit)):
        if not (isinstance(v, str) and v.strip()):
            raise ValueError(f"progress: {name} must be a non-empty string, got {v!r}")
    for name, v in (("interval_s", interval_s), ("interval_frac", interval_frac)):
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
            raise ValueError(f"progress: {name} must be a finite number > 0, got {v!r}")
    if interval_frac > 1:
        raise ValueError(f"progress: interval_frac must be in (0, 1], got {interval_frac!r}")


class IntervalLog:
    """One line on ``stream`` each time the count crosses another ``interval_frac`` of ``total`` or ``interval_s``
    seconds have passed since the last line, and one at ``close`` if the last count was not printed."""

    def __init__(self, total: int, desc: str, unit: str, *, stream: TextIO, interval_s: float = 60.0,
                 interval_frac: float = 0.1, initial: int = 0, clock: Callable[[], float] = time.monotonic):
        self.total, self.desc, self.unit, self.stream = total, desc, unit, stream
        self.interval_s, self.interval_frac, self._clock = interval_s, interval_frac, clock
        self.n = initial
        self._start_n, self._t0 = initial, clock()
        self._last_t, self._last_bucket, self._printed_n = self._t0, self._bucket(initial), initial
        self.closed = False

    def _bucket(self, n: int) -> int:
        return int(n / (self.total * self.interval_frac))

    def line(self) -> str:
        elapsed = self._clock() - self._t0
        done = self.n - self._start_n
        rate = done / elapsed if elapsed > 0 and done > 0 else None
        pct = 100.0 * self.n / self.total
        rate_s = "? " + self.unit + "/s" if rate is None else format_rate(rate, self.unit)
        eta = format_eta((self.total - self.n) / rate) if rate else "?"
        return f"[{self.desc}] {self.n}/{self.total} {self.unit} ({pct:.0f}%), {rate_s}, ETA {eta}"

    def _print(self) -> None:
        print(self.line(), file=self.stream, flush=True)
        self._printed_n = self.n

    def update(self, n: int = 1) -> None:
        self.n += n
        now, bucket = self._clock(), self._bucket(self.n)
        if bucket > self._last_bucket or now - self._last_t >= self.interval_s:
            self._last_bucket, self._last_t = bucket, now
            self._print()

    def close(self) -> None:
        if not self.closed and self.n != self._printed_n:
            self._print()
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _Bar:
    """tqdm behind the same update / close as :class:`IntervalLog`."""

    def __init__(self, total: int, desc: str, unit: str, *, stream: TextIO, initial: int = 0):
        from tqdm import tqdm

        self._bar = tqdm(total=total, desc=desc, unit=f" {unit}", file=stream, initial=initial, dynamic_ncols=True,
                         leave=True)

    @property
    def n(self) -> int:
        return self._bar.n

    def update(self, n: int = 1) -> None:
        self._bar.update(n)

    def close(self) -> None:
        self._bar.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def progress(total: int, desc: str, unit: str, *, initial: int = 0, stream: Optional[TextIO] = None,
             interval_s: float = 60.0, interval_frac: float = 0.1):
    """A progress display of ``total`` ``unit`` on ``stream`` (default stderr): tqdm on a terminal, else
    :class:`IntervalLog`. ``initial``: the count already done (a resumed run). Bad arguments: ``ValueError``."""
    _check(total, desc, unit, interval_s, interval_frac)
    if not (isinstance(initial, int) and not isinstance(initial, bool) and 0 <= initial <= total):
        raise ValueError(f"progress: initial must be an int in [0, total={total}], got {initial!r}")
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    if callable(isatty) and isatty():
        return _Bar(total, desc, unit, stream=stream, initial=initial)
    return IntervalLog(total, desc, unit, stream=stream, interval_s=interval_s, interval_frac=interval_frac,
                       initial=initial)
