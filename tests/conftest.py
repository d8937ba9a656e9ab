import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def artifacts_dir(tmp_path_factory):
    """Where tests leave files a person may want to look at (screenshots, strips)."""
    path = os.environ.get("SIMREAL_TEST_ARTIFACTS")
    if path:
        os.makedirs(path, exist_ok=True)
        import pathlib

        return pathlib.Path(path)
    return tmp_path_factory.mktemp("artifacts")
