"""Off-screen matplotlib figures and their PNG files, for every plot the project writes.

matplotlib's object API on an Agg canvas: no display, no global pyplot state, so plots can be drawn
from background threads, in Blender, and in tests. PNGs are written atomically (:mod:`.artifact`).
"""

from __future__ import annotations

import io
from pathlib import Path

from .artifact import write_bytes_atomic


def figure(width: float, height: float, dpi: float = 100, layout: str | None = "constrained"):
    """A new matplotlib ``Figure`` of ``width`` x ``height`` inches at ``dpi``, on its own Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=dpi, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def save_png(fig, path: str | Path, dpi: float | None = None) -> None:
    """Write ``fig`` to ``path`` as PNG, atomically; ``dpi`` None keeps the figure's own."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi="figure" if dpi is None else dpi)
    write_bytes_atomic(Path(path), buffer.getvalue())
