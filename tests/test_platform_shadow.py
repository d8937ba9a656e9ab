"""platform/ is installed as `simreal` and never shadows the standard library's `platform`."""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_stdlib_platform_works_from_repo_root():
    out = subprocess.run(
        [sys.executable, "-c", "import platform, sys; print(platform.system()); print(platform.__file__)"],
        cwd=ROOT, capture_output=True, text=True, check=True,
    )
    system, path = out.stdout.split("\n")[:2]
    assert system in {"Linux", "Darwin", "Windows"}
    assert str(ROOT / "platform") not in path


def test_no_init_in_platform():
    assert not (ROOT / "platform" / "__init__.py").exists()


def test_gymnasium_ids_registered_without_importing_simreal():
    code = (
        "import sys, gymnasium as gym\n"
        "ids = sorted(k for k in gym.registry if k.startswith('simreal/'))\n"
        "print(len(ids), 'simreal.envs' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd="/", capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["6", "False"]
