import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import hashlib  # noqa: E402
import importlib.util  # noqa: E402
import pathlib  # noqa: E402
import time  # noqa: E402

import pytest  # noqa: E402


def _py_digests(root: pathlib.Path) -> dict[str, str]:
    return {str(f.relative_to(root)): hashlib.sha256(f.read_bytes()).hexdigest()
            for f in root.rglob("*.py") if "__pycache__" not in f.parts}


def pytest_configure(config):
    """Refuse to test a stale install: ``pip install .`` copies platform/, so edits after it go untested."""
    checkout = pathlib.Path(__file__).resolve().parent.parent / "platform"
    spec = importlib.util.find_spec("simreal")
    if spec is None or not spec.submodule_search_locations:
        raise pytest.UsageError("simreal is not installed: run bash scripts/setup.sh --test")
    installed = pathlib.Path(list(spec.submodule_search_locations)[0]).resolve()
    if installed == checkout.resolve():
        return
    want, have = _py_digests(checkout), _py_digests(installed)
    stale = sorted(name for name in set(want) | set(have) if want.get(name) != have.get(name))
    if stale:
        raise pytest.UsageError(
            f"the installed simreal ({installed}) differs from this checkout's platform/ in {len(stale)} file(s), "
            f"e.g. {stale[0]}: run bash scripts/setup.sh --test (or put a link named simreal to platform/ first "
            f"on PYTHONPATH)")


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
