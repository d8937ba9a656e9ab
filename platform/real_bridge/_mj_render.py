"""A small offscreen MuJoCo renderer on an explicitly chosen OpenGL backend (EGL by default).

``mujoco.Renderer`` takes its OpenGL backend from ``MUJOCO_GL`` as it was when
mujoco was *first imported*; a script that imports mujoco before simreal thus
gets GLFW, which fails without a display. This renderer reads ``MUJOCO_GL`` at
construction instead (``simreal.real_bridge`` sets it to ``egl`` unless the
user chose another backend) and opens that backend's context itself, so the
import order does not matter.

It draws into MuJoCo's offscreen framebuffer (sized by the model's
``vis.global_.offwidth/offheight``) and reads back uint8 RGB, flipped to
top-row-first. Any failure to open the context becomes one ``RuntimeError``
that says what to install.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

EGL_INSTALL_HINT = (
    "MuJoCo could not open an OpenGL context (MUJOCO_GL={env!r}): {error}. "
    "Reality renders headless through EGL; on Debian/Ubuntu install it with "
    "`apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri` (Mesa's llvmpipe needs no GPU), "
    "and leave MUJOCO_GL unset or set it to 'egl'."
)


def egl_error_message(error: BaseException) -> str:
    """The one-line RuntimeError message for a renderer that cannot start, with what to install."""
    text = str(error).strip()
    first_line = text.splitlines()[0] if text else type(error).__name__
    return EGL_INSTALL_HINT.format(env=os.environ.get("MUJOCO_GL", ""), error=first_line)


def _gl_context_class() -> type:
    """The GLContext class of the backend ``MUJOCO_GL`` names now (egl, osmesa, or mujoco's own choice)."""
    backend = os.environ.get("MUJOCO_GL", "egl").strip().lower()
    if backend in ("egl", ""):
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        GLContext = mujoco.GLContext  # glfw / glx / ...: what mujoco picked at import
    return GLContext


class OffscreenRenderer:
    """Renders one fixed camera of ``model`` into ``width`` × ``height`` uint8 RGB frames."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(
                f"image {width}x{height} exceeds the model's offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}"
            )
        self._gl = None
        self._con: mujoco.MjrContext | None = None
        try:
            self._gl = _gl_context_class()(width, height)
            self._gl.make_current()
            self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        except Exception as e:  # any backend failure (ImportError, GLError, FatalError, ...) becomes one message
            self.close()
            raise RuntimeError(egl_error_message(e)) from e
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self.scene = mujoco.MjvScene(model, maxgeom=model.ngeom + 16)
        for flag in (
            mujoco.mjtRndFlag.mjRND_SHADOW,
            mujoco.mjtRndFlag.mjRND_REFLECTION,
            mujoco.mjtRndFlag.mjRND_SKYBOX,
            mujoco.mjtRndFlag.mjRND_HAZE,
            mujoco.mjtRndFlag.mjRND_FOG,
        ):
            self.scene.flags[flag] = False  # none is in the scene; off so that none can cost render time
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._buffer = np.empty((height, width, 3), dtype=np.uint8)
        self._model = model
        self.gl_renderer = _gl_renderer_string()
        """The OpenGL renderer's name, e.g. 'llvmpipe (LLVM 15.0.6, 256 bits)'."""

    def update_scene(self, data: mujoco.MjData, camera: mujoco.MjvCamera) -> None:
        """Copy the poses in ``data`` into the scene (hold the lock on ``data`` while calling this)."""
        mujoco.mjv_updateScene(self._model, data, self._option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, self.scene)

    def render(self) -> np.ndarray:
        """Draw the last updated scene; a new (height, width, 3) uint8 array, top row first."""
        if self._con is None:
            raise RuntimeError("render() called after close()")
        self._gl.make_current()
        mujoco.mjr_render(self._rect, self.scene, self._con)
        mujoco.mjr_readPixels(self._buffer, None, self._rect, self._con)
        return np.flipud(self._buffer).copy()  # OpenGL reads bottom row first

    def close(self) -> None:
        """Free the MuJoCo and OpenGL contexts; safe to call twice."""
        if self._con is not None and self._gl is not None:
            self._gl.make_current()
            self._con.free()
        self._con = None
        if self._gl is not None:
            self._gl.free()
        self._gl = None


def _gl_renderer_string() -> str:
    """The current OpenGL context's GL_RENDERER string, or '' when PyOpenGL cannot say."""
    try:
        from OpenGL import GL
    except ImportError:
        return ""
    name = GL.glGetString(GL.GL_RENDERER)
    return name.decode() if isinstance(name, bytes) else ""
