"""The web dashboard (viser): browse recorded episodes, sim/real pairs and their divergence in a browser.

``simreal dashboard --data DIR [DIR ...] --port 8080`` serves the datasets at
or below the named directories on http://127.0.0.1:8080 (``--host`` to bind
elsewhere). Per browser tab: pick a dataset and an episode (filtered and
sorted by return, success, out-of-area, length), move through time, see the
camera image (sim | reality | difference for pairs), the Panda posed from
the recorded joints with a ghost of the sim arm, the cube, goal, workspace
bounds and EE trail, and uPlot charts with a marker at the current frame.

The dashboard only reads the other layers' outputs: it imports
``simreal.data``, ``kinematics``, ``tasks``, ``scene`` and ``constants``, and
nothing imports it.

Only :class:`DashboardArgs` and :func:`dashboard_command` are imported
eagerly; the app (viser, trimesh, yourdfpy: seconds to import) loads on
first use of any other name, so ``simreal --help`` stays fast.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from simreal.dashboard._args import DashboardArgs, dashboard_command

_LAZY = {
    "DashboardApp": "simreal.dashboard.app",
    "ClientSession": "simreal.dashboard.app",
    "run_dashboard": "simreal.dashboard.app",
    "Catalog": "simreal.dashboard._catalog",
    "DatasetEntry": "simreal.dashboard._catalog",
    "EpisodeFilter": "simreal.dashboard._catalog",
    "select_episodes": "simreal.dashboard._catalog",
}

if TYPE_CHECKING:
    from simreal.dashboard._catalog import Catalog, DatasetEntry, EpisodeFilter, select_episodes
    from simreal.dashboard.app import ClientSession, DashboardApp, run_dashboard


def __getattr__(name: str) -> Any:
    """Import the heavy parts on first use (not cached here, so a test may patch them in their module)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'simreal.dashboard' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


__all__ = [
    "Catalog",
    "ClientSession",
    "DashboardApp",
    "DashboardArgs",
    "DatasetEntry",
    "EpisodeFilter",
    "dashboard_command",
    "run_dashboard",
    "select_episodes",
]
