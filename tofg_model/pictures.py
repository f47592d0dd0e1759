"""matplotlib for the model side's pictures, which it can do without: the model side installs
without matplotlib (``pip install 'tofg[model]'``; ``tofg[plots]`` adds it), and then the runs
write every table and file but ``loss.png``, ``compare.png`` and ``curves.png``."""

from __future__ import annotations

from typing import Any

MISSING = "matplotlib is not installed (pip install 'tofg[plots]'), so no pictures were drawn"


def pyplot() -> Any | None:
    """``matplotlib.pyplot`` on the file-only Agg backend, or None without matplotlib."""
    try:
        import matplotlib
    except ImportError:
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
