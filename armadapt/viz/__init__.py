"""Pictures of runs: meshcat playback (live and offline HTML) and plots.

``Viewer`` (live view for control scripts), ``play`` and ``write_html`` (replays of
run files), ``screenshot`` (headless Chromium), ``study_figure`` (the demo's plots).
Imported on first use: meshcat and matplotlib take a moment to load.
"""

from __future__ import annotations

import importlib

_NAMES = {
    "Viewer": ".viewer",
    "play": ".replay",
    "write_html": ".replay",
    "screenshot": ".browser",
    "study_figure": ".plots",
}

__all__ = sorted(_NAMES)


def __getattr__(name: str):
    if name in _NAMES:
        return getattr(importlib.import_module(_NAMES[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
