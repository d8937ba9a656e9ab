"""Build hook: ship ``simreal_gym.pth`` at the root of site-packages (see platform/_gym_plugin.py)."""

import os

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildPyWithPth(build_py):
    def run(self):
        super().run()
        self.copy_file("simreal_gym.pth", os.path.join(self.build_lib, "simreal_gym.pth"), preserve_mode=0)


setup(cmdclass={"build_py": BuildPyWithPth})
