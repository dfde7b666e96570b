"""The robot: description (URDF), kinematics, collision capsules, rigid-body dynamics, actuators
and the plant."""

from nnmpc.robot.actuator_check import ActuatorReport, check_actuators
from nnmpc.robot.actuators import ACTUATORS, Actuator, DCMotor, MotorParameters, TorqueSource
from nnmpc.robot.arm import ActuatedArm, build_robot
from nnmpc.robot.assets import packaged_urdf
from nnmpc.robot.collision import CapsuleSet, build_capsules
from nnmpc.robot.description import SerialChainDescription, load_description
from nnmpc.robot.dynamics import DynamicsTerms, RigidBodyDynamics
from nnmpc.robot.errors import RobotConfigError
from nnmpc.robot.friction import JointFriction
from nnmpc.robot.kinematics import ChainFrames, SerialChainKinematics
from nnmpc.robot.meshes import LinkMesh
from nnmpc.robot.plant import Plant

__all__ = [
    "ACTUATORS",
    "ActuatedArm",
    "Actuator",
    "ActuatorReport",
    "CapsuleSet",
    "ChainFrames",
    "DCMotor",
    "DynamicsTerms",
    "JointFriction",
    "LinkMesh",
    "MotorParameters",
    "Plant",
    "RigidBodyDynamics",
    "RobotConfigError",
    "SerialChainDescription",
    "SerialChainKinematics",
    "TorqueSource",
    "build_capsules",
    "build_robot",
    "check_actuators",
    "load_description",
    "packaged_urdf",
]
