"""Registers the ``simreal/...`` gymnasium ids as soon as gymnasium is imported.

Gymnasium 1.x no longer loads ``gymnasium.envs`` entry-point plugins, so the
wheel also installs ``simreal_gym.pth``, which runs ``install()`` at interpreter
start. ``install()`` imports nothing heavy: it adds a meta-path finder that waits
for ``gymnasium`` to be imported and then registers the ids with string entry
points, so ``gymnasium.make("simreal/Reach-sim-v0")`` works without importing
simreal first. The ``gymnasium.envs`` entry point in pyproject.toml serves
gymnasium versions that still load plugins.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys

TASKS = ("reach", "position", "push")
WORLDS = ("sim", "real")


def register_envs() -> None:
    """Register the six ids (idempotent); entry points are strings, so nothing heavy is imported."""
    from gymnasium.envs.registration import register, registry

    for task in TASKS:
        for world in WORLDS:
            env_id = f"simreal/{task.capitalize()}-{world}-v0"
            if env_id in registry:
                continue
            register(id=env_id, entry_point="simreal.envs:make_env", kwargs={"task": task, "world": world})


class _RegisterAfterGymnasium(importlib.abc.MetaPathFinder):
    """Finds nothing itself; wraps gymnasium's loader so the ids are registered right after it runs."""

    def find_spec(self, fullname, path, target=None):
        if fullname != "gymnasium":
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_register(module):
            exec_module(module)
            register_envs()

        spec.loader.exec_module = exec_then_register
        return spec


def install() -> None:
    """Arm the hook (called from ``simreal_gym.pth``); registers at once if gymnasium is already loaded."""
    if "gymnasium.envs.registration" in sys.modules:
        register_envs()
    elif not any(isinstance(f, _RegisterAfterGymnasium) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegisterAfterGymnasium())
