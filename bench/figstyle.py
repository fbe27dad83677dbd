"""The one style of every figure the harness draws (``bench plot``, grid reports, the
proxy and surrogate fidelity scatters): sizes for a two-column paper, 8 pt text,
200 dpi PNG beside an embeddable PDF.

Its own module so that training (``bench.learn.fidelity``) draws in the same style
without importing the plotting command, which itself reads checkpoints from ``bench.learn``.
"""

from __future__ import annotations

from pathlib import Path

COLUMN_IN = 3.5  # one IEEE column, inches
PAGE_IN = 7.16  # both columns


def figure_style():
    """``matplotlib.pyplot`` set to the one style of every figure (8 pt text, no top
    or right spines, tight bounding box, embeddable PDF fonts)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8, "legend.fontsize": 7,
                         "xtick.labelsize": 7, "ytick.labelsize": 7, "axes.spines.top": False,
                         "axes.spines.right": False, "savefig.bbox": "tight", "savefig.pad_inches": 0.02,
                         "pdf.fonttype": 42})
    return plt


def save_figure(fig, out: Path, stem: str) -> list[Path]:
    """``out/stem.png`` (200 dpi) and ``out/stem.pdf``, each written atomically."""
    import io

    from bench.store import atomic_write

    paths = []
    for ext, dpi in (("png", 200), ("pdf", None)):
        buf = io.BytesIO()
        fig.savefig(buf, format=ext, dpi=dpi)
        path = out / f"{stem}.{ext}"
        atomic_write(path, buf.getvalue())
        paths.append(path)
    return paths
