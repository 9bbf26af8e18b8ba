"""Figures on the non-interactive Agg backend (no display needed), saved and closed.

- ``pyplot()``: ``matplotlib.pyplot`` with the Agg backend selected.
- ``save_figure(fig, path)``: save (tight bounding box) and close.
- ``save_panels(fig, axes, path)``: grid lines and a small legend on every panel, a tight layout, then save.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path, dpi: int = 120) -> Path:
    """Saves and closes a matplotlib figure."""
    path = Path(path)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    pyplot().close(fig)
    return path


def save_panels(fig: Any, axes: Iterable[Any], path: str | Path) -> Path:
    """Grid lines and a small legend on every panel, a tight layout, then `save_figure`."""
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)
