"""The dashboard's command-line config and the command that opens it (light: no viser import).

Kept apart from :mod:`simreal.dashboard.app` because viser, trimesh and
yourdfpy take seconds to import, and ``simreal --help`` (which builds every
subcommand's config) must stay fast.
"""

from __future__ import annotations

import dataclasses
import shlex
from collections.abc import Sequence
from pathlib import Path

DEFAULT_PORT = 8080
DEFAULT_HOST = "127.0.0.1"


@dataclasses.dataclass
class DashboardArgs:
    """Browse recorded episodes in a web browser: pick a dataset and an episode, scrub, watch camera, arm and plots."""

    data: tuple[Path, ...]
    """Dataset directories, or folders searched for datasets (e.g. a `simreal gap` output holding pairs/<condition>/sim and .../real)."""
    port: int = DEFAULT_PORT
    """TCP port to serve on; 0 picks a free one. A taken port makes viser try the next ones (the printed URL is the one bound)."""
    host: str = DEFAULT_HOST
    """Interface to bind. The default serves this machine only; pass 0.0.0.0 deliberately to expose the dashboard on the network."""
    episode_cache: int = 16
    """Decoded episodes kept in memory, shared by all browser tabs."""
    shadows: bool = False
    """Cast shadows in the 3-D view. Off by default: the shadow passes quadruple the triangles drawn, which software WebGL (no GPU) feels."""

    def __post_init__(self) -> None:
        self.data = tuple(Path(p) for p in self.data)
        if not self.data:
            raise ValueError("data: expected at least one dataset directory, got none")
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise ValueError(f"port: expected an integer in 0..65535, got {self.port!r}")
        if not isinstance(self.host, str) or not self.host.strip():
            raise ValueError(f"host: expected an interface address such as '127.0.0.1', got {self.host!r}")
        if self.episode_cache < 1:
            raise ValueError(f"episode_cache: expected >= 1, got {self.episode_cache!r}")


def dashboard_command(paths: Sequence[str | Path], port: int = DEFAULT_PORT) -> str:
    """The shell command that opens the dashboard on ``paths``, quoted for a POSIX shell.

    ``simreal demo`` prints it for the datasets it wrote, e.g.
    ``simreal dashboard --data runs/demo/sim runs/demo/real --port 8080``.
    """
    if not paths:
        raise ValueError("paths: expected at least one dataset directory")
    return "simreal dashboard --data " + " ".join(shlex.quote(str(p)) for p in paths) + f" --port {int(port)}"
