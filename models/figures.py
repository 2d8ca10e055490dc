"""What every PNG of the project shares: figures without pyplot, plain tick labels, limit lines
that do not flatten the data, a title naming the run, and the rows a long series is drawn from
(:class:`Envelope`: every row, or each bucket's extremes, so that no spike is lost).

>>> fig, axes = figure(2, size=(9, 6))
>>> axes[0].plot(t, force); limit_lines(axes[0], force, [(-400.0, "force limit"), (400.0, "force limit")], "N")
>>> fig.suptitle(run_title("hil", "figure8", duration=3.0)); finish(fig); save(fig, path)

matplotlib is imported only when a figure is made (the commands that draw none do not wait for it).
"""

from __future__ import annotations

import datetime
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["LIMIT_SPAN", "PLOT_ROWS", "Envelope", "figure", "finish", "limit_lines", "plain_ticks", "run_title", "save"]

LIMIT_SPAN = 3.0
"""A limit line is drawn only while the range of the data and the lines drawn stays within this
many times the data's own range: the data then fill at least a third of the panel's height."""


PLOT_ROWS = 10000
"""Most rows an :class:`Envelope` gives a plot: a series of up to this many rows is plotted from
every row."""


class Envelope:
    """The rows to plot of a table that comes in blocks (``add``; column 0 the time, rising), in
    memory that does not grow with its rows: every row while there are at most ``limit``; beyond,
    per bucket of ``size`` consecutive rows (a power of two, doubled as the rows come, the first
    bucket starting at the first row) the smallest and the largest value of each column, in the
    order they came, so that a one-row spike is drawn whatever the table's length. NaN values are
    ignored (a bucket of NaN only stays NaN).

    :meth:`rows` gives two rows per bucket (one for a bucket of one row): the first holds each
    column's earlier extreme, the second its later one; their times are the bucket's first and
    last (a bucket spans at most 2 / ``limit`` of the table). :meth:`firsts` gives the first row
    of each bucket: every ``size``-th row, whole rows for what needs them (finite differences, a
    3-D scene). Memory: the rows themselves up to ``limit`` (8 bytes a value), then 25 bytes a
    value of at most ``limit / 2`` buckets."""

    def __init__(self, limit: int = PLOT_ROWS):
        if int(limit) < 4:
            raise ValueError(f"Envelope: limit = {limit!r}: expected at least 4 rows")
        self.limit = int(limit)
        self.size = 1
        """Rows per bucket."""
        self.seen = 0
        """Rows added."""
        self.width: int | None = None
        self._raw: list[np.ndarray] = []  # the rows while size is 1
        self._chunks: list[tuple[np.ndarray, ...]] = []  # complete buckets: lo, hi, first, lo_first, count
        self._buckets = 0
        self._open: tuple[np.ndarray, ...] | None = None  # the last bucket while it has fewer than size rows

    def add(self, block: Any, columns: Sequence[str] = ()) -> None:
        """Rows (a 2-D array) after those added before; ``columns`` is ignored (the signature of
        a :class:`~hexapod.controller.runtime.Recorder` consumer)."""
        block = np.asarray(block, dtype=float)
        if block.ndim != 2 or (self.width is not None and block.shape[1] != self.width):
            raise ValueError(f"Envelope.add: block of shape {block.shape}; expected (rows, {self.width or 'columns'})")
        n = len(block)
        if not n:
            return
        self.width = block.shape[1]
        if self.size == 1:
            self._raw.append(block.copy())
            self.seen += n
            if self.seen > self.limit:  # the rows into the smallest buckets that fit
                raw, self._raw = np.concatenate(self._raw), []
                size = 4
                while 2 * -(-self.seen // size) > self.limit:
                    size *= 2
                self.size, self.seen = size, 0
                self._bucket(raw)
            return
        self._bucket(block)
        while self._count() > self.limit:
            self._double()

    def _bucket(self, block: np.ndarray) -> None:
        n, i = len(block), 0
        self.seen += n
        if self._open is not None:
            take = min(self.size - int(self._open[4][0]), n)
            self._open = _merged(self._open, _reduced(block[None, :take]))
            i = take
            if int(self._open[4][0]) == self.size:
                self._push(self._open)
                self._open = None
        full = (n - i) // self.size
        if full:
            self._push(_reduced(block[i:i + full * self.size].reshape(full, self.size, -1)))
            i += full * self.size
        if i < n:
            self._open = _reduced(block[None, i:])

    def _push(self, buckets: tuple[np.ndarray, ...]) -> None:
        self._chunks.append(buckets)
        self._buckets += len(buckets[0])

    def _count(self) -> int:
        """The rows :meth:`rows` gives now."""
        return self._buckets * 2 + (0 if self._open is None else min(int(self._open[4][0]), 2))

    def _all(self) -> tuple[np.ndarray, ...] | None:
        if not self._chunks:
            return None
        if len(self._chunks) > 1:
            self._chunks = [tuple(np.concatenate(parts) for parts in zip(*self._chunks))]
        return self._chunks[0]

    def _double(self) -> None:
        """Buckets of twice the size: each pair of neighbours merged (an odd last one merged
        with the open bucket, which it then is)."""
        every = self._all()
        self.size *= 2
        if every is None:
            return
        nb = len(every[0])
        pairs = nb - nb % 2
        merged = _merged(tuple(a[0:pairs:2] for a in every), tuple(a[1:pairs:2] for a in every))
        if nb % 2:
            last = tuple(a[-1:] for a in every)
            self._open = last if self._open is None else _merged(last, self._open)
        self._chunks, self._buckets = ([merged] if pairs else []), pairs // 2

    def _buckets_now(self) -> tuple[np.ndarray, ...] | None:
        every = self._all()
        parts = [p for p in (every, self._open) if p is not None]
        if not parts:
            return None
        return parts[0] if len(parts) == 1 else tuple(np.concatenate(x) for x in zip(*parts))

    def _rows_raw(self) -> np.ndarray:
        if len(self._raw) > 1:
            self._raw = [np.concatenate(self._raw)]
        return self._raw[0] if self._raw else np.zeros((0, self.width or 0))

    def rows(self) -> np.ndarray:
        """The rows to plot (class docstring), in time order."""
        if self.size == 1:
            return self._rows_raw()
        b = self._buckets_now()
        if b is None:
            return np.zeros((0, self.width or 0))
        lo, hi, _, early, count = b
        out = np.stack([np.where(early, lo, hi), np.where(early, hi, lo)], axis=1).reshape(-1, lo.shape[1])
        keep = np.ones(len(out), dtype=bool)
        keep[1::2] = count > 1  # a bucket of one row: that row once
        return out[keep]

    def firsts(self) -> np.ndarray:
        """The first row of each bucket: every ``size``-th row from the first."""
        if self.size == 1:
            return self._rows_raw()
        b = self._buckets_now()
        return np.zeros((0, self.width or 0)) if b is None else b[2].copy()


def _reduced(part: np.ndarray) -> tuple[np.ndarray, ...]:
    """(buckets, size, columns) rows: per bucket and column the smallest and largest value (NaN
    ignored), the bucket's first row, whether the smallest came first (or with the largest),
    the bucket's rows."""
    k, size, _ = part.shape
    nan = np.isnan(part)
    a = np.where(nan, np.inf, part).argmin(axis=1)
    b = np.where(nan, -np.inf, part).argmax(axis=1)
    lo = np.take_along_axis(part, a[:, None, :], axis=1)[:, 0, :]
    hi = np.take_along_axis(part, b[:, None, :], axis=1)[:, 0, :]
    return lo, hi, part[:, 0, :].copy(), a <= b, np.full(k, size)


def _merged(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    """Buckets ``a`` and the buckets ``b`` right after them as one each (ties: the earlier)."""
    lo_a, lo_b = np.where(np.isnan(a[0]), np.inf, a[0]), np.where(np.isnan(b[0]), np.inf, b[0])
    hi_a, hi_b = np.where(np.isnan(a[1]), -np.inf, a[1]), np.where(np.isnan(b[1]), -np.inf, b[1])
    low, high = lo_b < lo_a, hi_b > hi_a  # the extreme from the later bucket
    # the smallest first: both from one bucket, as in it; else the one from the earlier bucket
    early = np.where(low == high, np.where(low, b[3], a[3]), high)
    return np.where(low, b[0], a[0]), np.where(high, b[1], a[1]), a[2], early, a[4] + b[4]


def figure(rows: int, cols: int = 1, *, size: tuple[float, float], sharex: bool | str = True,
           layout: str | None = None, **kwargs: Any) -> tuple[Figure, Any]:
    """A figure and its grid of axes, without pyplot (no global backend or figure list);
    ``kwargs`` go to ``Figure.subplots``."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout=layout)
    return fig, fig.subplots(rows, cols, sharex=sharex, **kwargs)


def plain_ticks(fig: Figure) -> None:
    """Tick labels as plain numbers on every axis of ``fig``: no offset ("+4e2") and no
    scientific factor above the axis, whose numbers could not be read without it."""
    from matplotlib.ticker import ScalarFormatter

    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            fmt = axis.get_major_formatter()
            if isinstance(fmt, ScalarFormatter):
                fmt.set_useOffset(False)
                fmt.set_scientific(False)


def limit_lines(ax: Axes, data: Any, limits: Sequence[tuple[float, str]], unit: str, *,
                span: float = LIMIT_SPAN, fmt: str = ".3g") -> list[float]:
    """Draw the limits (value, name) the finite ``data`` come near as dashed red lines, nearest
    first, while the data and the lines drawn span at most ``span`` times the data's range; the
    others are named in a note in the panel with the data's margin to them. Returns the values
    drawn. Data that reach or cross a limit always get its line."""
    values = np.asarray(data, dtype=float)
    values = values[np.isfinite(values)]
    if not values.size:
        return []
    lo, hi = float(values.min()), float(values.max())
    width = max(hi - lo, 1e-12 * max(1.0, abs(lo), abs(hi)))
    drawn: list[float] = []
    off: list[str] = []
    for value, name in sorted(limits, key=lambda lv: max(lo - lv[0], lv[0] - hi, 0.0)):
        margin = max(lo - value, value - hi, 0.0)
        if margin == 0.0 or max(hi, value) - min(lo, value) <= span * width:
            ax.axhline(value, color="r", ls="--", lw=1)
            lo, hi = min(lo, value), max(hi, value)
            drawn.append(value)
        else:
            off.append(f"{name} {value:{fmt}} {unit}: margin {margin:{fmt}} {unit}".replace("  ", " "))
    if off:
        ax.text(0.01, 0.97, "off scale: " + "; ".join(off), transform=ax.transAxes, fontsize=7, va="top",
                color="r", bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none", "pad": 1})
    return drawn


def run_title(command: str, name: str, *, duration: float | None = None, detail: str = "",
              when: datetime.datetime | None = None) -> str:
    """``hexapod COMMAND NAME, 3.000 s, DETAIL, 2026-12-18 15:57 UTC``: which run a figure is of."""
    when = datetime.datetime.now(datetime.timezone.utc) if when is None else when
    parts = [f"hexapod {command} {name}".rstrip()]
    if duration is not None:
        parts.append(f"{duration:.3f} s")
    if detail:
        parts.append(detail)
    parts.append(when.strftime("%Y-%m-%d %H:%M UTC"))
    return ", ".join(parts)


def finish(fig: Figure) -> Figure:
    """Plain ticks and a tight layout: the last step before saving."""
    plain_ticks(fig)
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    return fig


def save(fig: Figure, path: Path, dpi: int = 90) -> None:
    fig.savefig(path, format="png", dpi=dpi)
