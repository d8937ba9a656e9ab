"""The light render variant of the Panda URDF that PyBullet loads.

The ``pybullet_data`` Panda's visual meshes (``meshes/visual/*.obj``, ~9 MB of
triangles) cost TinyRenderer 18-45 ms per 64x64 frame on this CPU. Its collision
meshes (``meshes/collision/*.obj``) are the same links' convex-ish hulls at a
fraction of the triangles (3,440 in all), and render in ~2 ms. The sim therefore draws the
arm with its collision meshes, in the flat ``scene.COLOR_ROBOT``. Kinematics,
inertials and collision geometry are untouched, so the variant is the same robot
as the one Pinocchio and MuJoCo load; only its *look* differs, and a different
look between the two worlds is part of the intended visual gap.

The variant is written once into a cache directory, named by a hash of its
content, atomically (temp file + ``os.replace``), so concurrent processes never
read a half-written file.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile

from simreal import scene

_CACHE_ENV = "SIMREAL_CACHE_DIR"


def cache_dir() -> str:
    """Writable cache directory: ``$SIMREAL_CACHE_DIR``, else ``$XDG_CACHE_HOME/simreal``, else ``~/.cache/simreal``.

    Falls back to a ``simreal`` folder in the system temp dir when the first
    choice cannot be created (read-only home on a cluster node, for example).
    """
    base = os.environ.get(_CACHE_ENV) or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "simreal"
    )
    for path in (base, os.path.join(tempfile.gettempdir(), "simreal")):
        try:
            os.makedirs(path, exist_ok=True)
        except OSError:
            continue
        if os.access(path, os.W_OK):
            return path
    raise RuntimeError(f"no writable cache directory for simreal assets: tried {base!r} and the temp dir; set ${_CACHE_ENV}")


def light_panda_urdf_text(urdf_path: str | None = None) -> str:
    """The Panda URDF with collision meshes as visuals, absolute mesh paths and the robot colour.

    Every ``package://meshes/visual/X.obj`` becomes ``<pkg>/meshes/collision/X.obj``
    (each visual mesh of this URDF has a collision counterpart of the same name),
    the remaining ``package://`` URIs become absolute, and every material colour
    becomes ``scene.COLOR_ROBOT``.
    """
    src = urdf_path or scene.panda_urdf_path()
    pkg = os.path.dirname(src)
    with open(src, encoding="utf-8") as f:
        text = f.read()

    def _mesh(match: re.Match[str]) -> str:
        rel = match.group(1)
        if rel.startswith("meshes/visual/"):
            light = "meshes/collision/" + rel[len("meshes/visual/") :]
            if os.path.isfile(os.path.join(pkg, light)):
                rel = light
        path = os.path.join(pkg, rel)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"Panda mesh {path!r} referenced by {src!r} is missing: reinstall the 'pybullet' wheel")
        return f'filename="{path}"'

    text = re.sub(r'filename="package://([^"]+)"', _mesh, text)
    r, g, b = scene.COLOR_ROBOT
    text = re.sub(r'<color rgba="[^"]*"\s*/>', f'<color rgba="{r} {g} {b} 1"/>', text)
    return text


def light_panda_urdf_path(urdf_path: str | None = None) -> str:
    """Path of the cached light URDF (written on first use, atomically); see the module docstring."""
    text = light_panda_urdf_text(urdf_path)
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()[:12]
    directory = cache_dir()
    path = os.path.join(directory, f"panda_light_{digest}.urdf")
    if os.path.isfile(path):
        return path
    fd, tmp = tempfile.mkstemp(prefix=".panda_light_", suffix=".urdf.tmp", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
