"""Former import path of the arm (``nnmpc.robot.motors``); the arm lives in :mod:`nnmpc.robot.arm`."""

from nnmpc.robot.arm import ActuatedArm, build_robot

__all__ = ["ActuatedArm", "build_robot"]
