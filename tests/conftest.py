import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import time  # noqa: E402

import pytest  # noqa: E402


def wait_until(pred, what: str, timeout_s: float = 30.0):
    """Poll ``pred`` every 50 ms until it returns something truthy; AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture(scope="session")
def artifacts_dir(tmp_path_factory):
    """Where tests leave files a person may want to look at (screenshots, strips)."""
    path = os.environ.get("SIMREAL_TEST_ARTIFACTS")
    if path:
        os.makedirs(path, exist_ok=True)
        import pathlib

        return pathlib.Path(path)
    return tmp_path_factory.mktemp("artifacts")
