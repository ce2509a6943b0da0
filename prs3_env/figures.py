"""One style for every figure of the kit: the pages' figures and the commands' ``--plot``.

* **Colours**: the Okabe-Ito palette (Okabe and Ito, "Color universal design", 2008), which
  readers with any common colour-vision deficiency tell apart; black is kept for the
  reference (:data:`REFERENCE`, dashed), so that no controller shares its colour; the series
  take :data:`SERIES` in turn.
* **Layout**: matplotlib's constrained layout, which keeps tick labels, titles and legends
  from overlapping one another; legends go beside or below the data (:func:`legend_right`,
  :func:`legend_below`), never over it; :func:`overlaps` finds what still collides (tests).
* **Files**: :func:`save` writes PNG at :data:`DPI` dots per inch and, beside it, PDF and SVG
  with their text kept as text (TrueType in the PDF), for a paper's figures.

Every drawing function draws inside :func:`style`::

    with figures.style():
        fig, axes = figures.subplots(2, 1, figsize=(8, 6), sharex=True)
        ...
        figures.save(fig, path)
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

#: Okabe-Ito's eight colours.
OKABE_ITO = {"black": "#000000", "orange": "#E69F00", "sky_blue": "#56B4E9",
             "green": "#009E73", "yellow": "#F0E442", "blue": "#0072B2",
             "vermillion": "#D55E00", "purple": "#CC79A7"}
#: The reference's colour and line style (no series uses it).
REFERENCE = {"color": OKABE_ITO["black"], "ls": "--", "lw": 1.4}
#: The colours series take in turn (yellow last: it is the faintest on white).
SERIES = tuple(OKABE_ITO[name] for name in ("blue", "vermillion", "green", "orange", "purple",
                                            "sky_blue", "yellow"))
#: Resolution of the PNG files [dots per inch].
DPI = 200
#: The files :func:`save` writes, the first the one it returns.
FORMATS = ("png", "pdf", "svg")


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed), imported when first
    drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def rc() -> dict[str, Any]:
    """The kit's matplotlib settings (:func:`style` applies them)."""
    from cycler import cycler

    return {"axes.prop_cycle": cycler(color=list(SERIES)), "axes.grid": True,
            "grid.alpha": 0.3, "grid.linewidth": 0.6, "font.size": 9,
            "axes.titlesize": 9, "axes.labelsize": 9, "legend.fontsize": 7.5,
            "xtick.labelsize": 8, "ytick.labelsize": 8, "figure.titlesize": 10,
            "legend.frameon": False, "savefig.dpi": DPI, "pdf.fonttype": 42,
            "svg.fonttype": "none", "lines.linewidth": 1.1}


@contextlib.contextmanager
def style() -> Iterator[None]:
    """Draw with the kit's settings (:func:`rc`) inside the block, leaving matplotlib's own
    untouched outside it."""
    plt = pyplot()
    with plt.rc_context(rc()):
        yield


def subplots(nrows: int = 1, ncols: int = 1, **kwargs: Any) -> tuple[Any, Any]:
    """``plt.subplots`` with constrained layout; ``squeeze`` as matplotlib's (default True)."""
    return pyplot().subplots(nrows, ncols, layout="constrained", **kwargs)


def legend_right(ax: Any, **kwargs: Any) -> Any:
    """The legend of ``ax`` to the right of its data (outside the axes)."""
    return ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                     **kwargs)


def legend_below(ax: Any, ncols: int = 1, **kwargs: Any) -> Any:
    """The legend of ``ax`` under its x axis label (outside the axes)."""
    return ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), borderaxespad=0.0,
                     ncols=ncols, **kwargs)


def legend_above(ax: Any, ncols: int = 1, **kwargs: Any) -> Any:
    """The legend of ``ax`` over its data area, left-aligned (outside the axes)."""
    return ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.02), borderaxespad=0.0,
                     ncols=ncols, **kwargs)


def reference_line(ax: Any, x: Any, y: Any, label: str | None = "reference",
                   **kwargs: Any) -> Any:
    """The reference drawn as every figure draws it (:data:`REFERENCE`)."""
    return ax.plot(x, y, label=label, **{**REFERENCE, **kwargs})


def save(fig: Any, path: str | Path, formats: Sequence[str] = FORMATS) -> Path:
    """Write ``fig`` as ``path`` with its suffix replaced by each of ``formats`` (PNG at
    :data:`DPI`, PDF, SVG), close it and return the first file's path."""
    plt = pyplot()
    path = Path(path)
    out = [path.with_suffix("." + fmt) for fmt in formats]
    try:
        for k, file in enumerate(out):
            fig.savefig(file, dpi=DPI)
            if k == 0:
                # the first file's layout holds for the others: the three formats are laid out
                # alike, and the constrained layout is not solved again for each (a quarter of
                # the time of a figure of nine axes)
                fig.set_layout_engine("none")
    finally:
        plt.close(fig)
    return out[0]


def _extents(texts: Sequence[Any], renderer: Any) -> list[Any]:
    return [t.get_window_extent(renderer) for t in texts
            if t.get_visible() and t.get_text().strip()]


def overlaps(fig: Any) -> list[str]:
    """What collides in ``fig`` once drawn: two tick labels of one axis, a legend over its
    axes' data area, an axes' title or labels over another axes (empty: nothing)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    found = []
    axes = [ax for ax in fig.axes if ax.get_visible() and ax.axison]
    for k, ax in enumerate(axes):
        for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            lo, hi = sorted(getattr(ax, f"get_{name}lim")())
            ticks = sorted((t for t in (*axis.get_major_ticks(), *axis.get_minor_ticks())
                            if lo <= t.get_loc() <= hi), key=lambda t: t.get_loc())
            boxes = _extents([t.label1 for t in ticks], renderer)  # major and minor together
            if any(a.overlaps(b) for a, b in zip(boxes, boxes[1:], strict=False)):
                found.append(f"axes {k}: {name} tick labels overlap")
        legend = ax.get_legend()
        if legend is not None and legend.get_window_extent(renderer).overlaps(ax.bbox):
            found.append(f"axes {k}: its legend lies over its data")
        mine = _extents([ax.title, ax.xaxis.label, ax.yaxis.label], renderer)
        for j, other in enumerate(axes):
            if j != k and any(box.overlaps(other.bbox) for box in mine):
                found.append(f"axes {k}: its title or axis labels overlap axes {j}")
    return found
