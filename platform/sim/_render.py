"""Camera rendering for the PyBullet sim: renderer choice, camera matrices, quiet plugin loading.

Two renderers ship in the pybullet wheel:

- ``tiny``: TinyRenderer, PyBullet's built-in CPU rasteriser. Needs no OpenGL and
  is deterministic (plain CPU code, no driver). A 64x64 frame of the push scene
  took 2.1 ms with the light render meshes (``_assets``) and 24.5 ms with the
  Panda's full visual meshes (best of 5 x 40 frames, 2-core CPU); the static
  backdrop below brings the light-mesh frame to 1.6 ms.
- ``egl``: the ``eglRenderer`` plugin (``ER_BULLET_HARDWARE_OPENGL``) on whatever
  EGL/OpenGL driver the machine has. On Mesa llvmpipe (no GPU) the same frame
  took 25.7 ms with the light meshes and 40.1 ms with the full ones: a fixed
  per-frame cost dominates, so it is ~12x slower than ``tiny`` here. It also
  draws shadows and specular highlights, which TinyRenderer does not.

``auto`` therefore picks ``tiny``, the fastest measured option, and falls back
to ``egl`` only when TinyRenderer cannot render (it never failed in practice).
The choice is recorded in ``PyBulletBridge.engine_info()``.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import importlib.util
import sys
from collections.abc import Iterator
from typing import Any, Literal

import numpy as np

from simreal import scene

RendererName = Literal["auto", "egl", "tiny"]
RENDERER_NAMES = ("auto", "egl", "tiny")

INSTALL_HINT = "install an EGL/OpenGL driver (Debian: apt-get install libegl1 libgl1-mesa-dri libegl-mesa0)"

# TinyRenderer lighting: a light above and in front of the scene (world frame direction
# *towards* the light), mostly ambient so that no face of the red cube goes dark.
LIGHT_DIRECTION = (0.6, 0.3, 1.0)
LIGHT_AMBIENT = 0.6
LIGHT_DIFFUSE = 0.45
LIGHT_SPECULAR = 0.05


def _flush_c_stdio() -> None:
    """``fflush(NULL)``: push C-level buffered output of every stream to its descriptor."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


@contextlib.contextmanager
def quiet_stdout(fds: tuple[int, ...] = (1,)) -> Iterator[None]:
    """Silence C-level writes to the file descriptors ``fds`` (default: stdout) inside the block.

    PyBullet prints from C (``pybullet build time`` on stderr at import,
    ``argv[0]=`` on connect, the EGL plugin's device banner, ``Destroy EGL OpenGL
    window``); redirecting ``sys.stdout`` does not catch those, so the
    descriptors themselves are pointed at ``/dev/null``. When a descriptor cannot
    be duplicated (an embedded interpreter without one), the block runs unsilenced.
    """
    saved: list[tuple[int, int]] = []
    usable = True
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        for fd in fds:
            saved.append((fd, os.dup(fd)))
    except (OSError, ValueError, AttributeError):
        usable = False
        for _, copy in saved:
            os.close(copy)
    if not usable:
        yield
        return
    try:
        with open(os.devnull, "w", encoding="utf-8") as devnull:
            for fd, _ in saved:
                os.dup2(devnull.fileno(), fd)
        yield
    finally:
        _flush_c_stdio()  # C stdio buffers what was printed; flush it while it still goes to /dev/null
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)


with quiet_stdout((1, 2)):  # the import prints its build time
    import pybullet


def camera_matrices(camera: scene.CameraSpec) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """PyBullet's (view, projection) matrices for ``camera``: 16 floats each, column-major.

    ``computeProjectionMatrixFOV`` takes the *vertical* field of view, as
    ``CameraSpec.fovy_deg`` is, so the image matches ``CameraSpec.project``.
    """
    view = pybullet.computeViewMatrix(
        cameraEyePosition=list(camera.eye_pos_m),
        cameraTargetPosition=list(camera.target_pos_m),
        cameraUpVector=list(camera.up),
    )
    proj = pybullet.computeProjectionMatrixFOV(
        fov=camera.fovy_deg, aspect=camera.width_px / camera.height_px, nearVal=camera.near_m, farVal=camera.far_m
    )
    return tuple(view), tuple(proj)


def load_egl_plugin(client: Any) -> int:
    """Load the ``eglRenderer`` plugin into ``client`` (a BulletClient), quietly; return its id or -1.

    Must be called before any body is created: the plugin only draws the visual
    shapes registered after it was loaded.
    """
    spec = importlib.util.find_spec("eglRenderer")  # a shared library inside the pybullet wheel
    if spec is None or spec.origin is None:
        return -1
    with quiet_stdout((1, 2)):  # the plugin prints its EGL device choice to stderr
        return int(client.loadPlugin(spec.origin, "_eglRendererPlugin"))


class Renderer:
    """Renders ``camera`` from one PyBullet client into an RGB uint8 image ``(H, W, 3)``.

    Background pixels (where no body is hit) are painted ``scene.COLOR_BACKGROUND``:
    with TinyRenderer by the segmentation mask (its own background is white),
    with EGL where the depth buffer is at the far plane (its own is lavender).

    Static backdrop (TinyRenderer). Shading the table costs TinyRenderer ~0.6 ms of
    a ~2.1 ms frame (it covers every pixel). The table and the background never
    change and nothing above the table can be hidden by it (the camera is above
    the table too), so ``capture_backdrop`` renders them once, the bridge then
    hides the table from the renderer, and each frame fills the pixels no body
    covers from the backdrop. The result is the same image, pixel for pixel
    (tests/test_sim_pybullet.py checks it against a render with the table drawn).
    """

    def __init__(self, client: Any, camera: scene.CameraSpec, kind: Literal["egl", "tiny"]) -> None:
        self.camera = camera
        self.kind = kind
        self.view, self.proj = camera_matrices(camera)
        self.background_rgb_u8 = np.round(np.asarray(scene.COLOR_BACKGROUND) * 255.0).astype(np.uint8)
        self._get_camera_image = functools.partial(
            pybullet.getCameraImage,
            camera.width_px,
            camera.height_px,
            viewMatrix=self.view,
            projectionMatrix=self.proj,
            renderer=pybullet.ER_BULLET_HARDWARE_OPENGL if kind == "egl" else pybullet.ER_TINY_RENDERER,
            # The segmentation mask costs EGL a second pass; TinyRenderer makes it anyway.
            flags=pybullet.ER_NO_SEGMENTATION_MASK if kind == "egl" else 0,
            shadow=0,
            lightDirection=list(LIGHT_DIRECTION),
            lightAmbientCoeff=LIGHT_AMBIENT,
            lightDiffuseCoeff=LIGHT_DIFFUSE,
            lightSpecularCoeff=LIGHT_SPECULAR,
            physicsClientId=client._client,  # BulletClient's client id (no public accessor)
        )
        self._backdrop_rgb: np.ndarray | None = None  # (H, W, 3) uint8, where no body is drawn

    def capture_backdrop(self) -> None:
        """Render the scene as it is now (only the static bodies in it) as the backdrop of later frames."""
        self._backdrop_rgb = None
        self._backdrop_rgb = self._render()

    def render(self) -> np.ndarray:
        """One frame, uint8 ``(H, W, 3)``."""
        if self.kind == "egl":  # the plugin prints driver banners on first use
            with quiet_stdout():
                return self._render()
        return self._render()

    def _render(self) -> np.ndarray:
        W, H = self.camera.width_px, self.camera.height_px
        _, _, rgba, depth, seg = self._get_camera_image()
        rgb = np.array(np.reshape(rgba, (H, W, 4))[:, :, :3], dtype=np.uint8)  # (H, W, 3), a fresh copy
        if self.kind == "tiny":
            empty = np.reshape(seg, (H, W)) < 0
            rgb[empty] = self.background_rgb_u8 if self._backdrop_rgb is None else self._backdrop_rgb[empty]
        else:  # EGL ignores rgbBackground in DIRECT mode; nothing was drawn where depth is at the far plane
            rgb[np.reshape(depth, (H, W)) >= 1.0] = self.background_rgb_u8
        return rgb


def probe(client: Any, kind: Literal["egl", "tiny"]) -> str | None:
    """Render one tiny frame with ``kind``; None when it works, else the reason it failed."""
    flag = pybullet.ER_BULLET_HARDWARE_OPENGL if kind == "egl" else pybullet.ER_TINY_RENDERER
    try:
        with quiet_stdout():
            out = client.getCameraImage(4, 4, renderer=flag)
    except pybullet.error as e:
        return str(e)
    if out[0] != 4 or out[1] != 4:
        return f"returned a {out[0]}x{out[1]} image for a 4x4 request"
    return None
