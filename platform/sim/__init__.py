"""The imperfect simulator: a PyBullet build of the shared scene behind the ``RobotBridge`` interface.

``PyBulletBridge`` is the sim world's bridge; the reality stand-in (MuJoCo) lives
in ``simreal.real_bridge``. Both subclass ``ControlledPandaBridge``, so both turn
the same EE-velocity actions into joint targets with the same QP.
"""

from simreal.sim._pybullet_bridge import SUBSTEPS, TIMESTEP_S, PyBulletBridge

__all__ = ["PyBulletBridge", "SUBSTEPS", "TIMESTEP_S"]
