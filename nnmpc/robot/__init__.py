"""The robot: description (URDF), kinematics, rigid-body dynamics, motors and the plant."""

from nnmpc.robot.actuators import ActuatorReport, check_actuators
from nnmpc.robot.description import (
    RobotConfigError,
    SerialChainDescription,
    load_description,
    packaged_urdf,
)
from nnmpc.robot.dynamics import DynamicsTerms, RigidBodyDynamics
from nnmpc.robot.kinematics import ChainFrames, SerialChainKinematics
from nnmpc.robot.motors import ActuatedArm, MotorParameters, build_robot
from nnmpc.robot.plant import Plant

__all__ = [
    "ActuatedArm",
    "ActuatorReport",
    "ChainFrames",
    "DynamicsTerms",
    "MotorParameters",
    "Plant",
    "RigidBodyDynamics",
    "RobotConfigError",
    "SerialChainDescription",
    "SerialChainKinematics",
    "build_robot",
    "check_actuators",
    "load_description",
    "packaged_urdf",
]
