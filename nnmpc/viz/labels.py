"""Names of per-joint series, shared by the recording and the report.

Series are named by what the robot's actuators take (``robot.input_name``): ``V1…Vn`` for
DC-motor voltages, ``τ1…τn`` for torques, ``u1…un`` for anything else; joint angles ``θ1…θn``,
velocities ``dθ1/dt…`` (the viewer's font has no combining dot for θ̇). Indices are 1-based, as
in the paper. Nothing here assumes a joint count.
"""

from __future__ import annotations

from dataclasses import dataclass

#: robot.input_name → (symbol, unit, plural noun) of the actuator input u.
INPUTS: dict[str, tuple[str, str, str]] = {"voltage": ("V", "V", "voltages"), "torque": ("τ", "N m", "torques")}
GENERIC_INPUT = ("u", "", "inputs")


def indexed(prefix: str, n: int) -> list[str]:
    """``[prefix1, …, prefixn]``, 1-based."""
    return [f"{prefix}{i + 1}" for i in range(int(n))]


@dataclass(frozen=True)
class JointLabels:
    """Labels of the per-joint series of an arm with ``n_joints`` joints.

    input_name: ``"voltage"``, ``"torque"`` or another actuator kind (named ``u``).
    link_names: the moving links' names (``link1…``) for masses and distances.
    """

    n_joints: int
    input_name: str = "voltage"
    link_names: tuple[str, ...] = ()

    @property
    def input_symbol(self) -> str:
        return INPUTS.get(self.input_name, GENERIC_INPUT)[0]

    @property
    def input_unit(self) -> str:
        return INPUTS.get(self.input_name, GENERIC_INPUT)[1]

    @property
    def input_title(self) -> str:
        """``voltages (V)``, ``torques (N m)`` or ``inputs u``."""
        sym, unit, noun = INPUTS.get(self.input_name, GENERIC_INPUT)
        return f"{noun} ({unit})" if unit else f"{noun} {sym}"

    @property
    def input_group(self) -> str:
        """The recording's group of the input series (``plots/<group>/u``)."""
        return self.input_name if self.input_name in INPUTS else "input"

    @property
    def inputs(self) -> list[str]:
        return indexed(self.input_symbol, self.n_joints)

    @property
    def angles(self) -> list[str]:
        return indexed("θ", self.n_joints)

    @property
    def velocities(self) -> list[str]:
        return [f"dθ{i + 1}/dt" for i in range(self.n_joints)]

    @property
    def links(self) -> list[str]:
        return list(self.link_names) if len(self.link_names) == self.n_joints else indexed("link ", self.n_joints)

    @classmethod
    def of_robot(cls, robot) -> JointLabels:
        """Labels of ``robot`` (an arm with ``n_joints``, ``description.link_names`` and
        ``input_name``; arms that predate ``input_name`` are DC-motor arms: voltage)."""
        desc = getattr(robot, "description", None)
        links = tuple(getattr(desc, "link_names", ()) or ())
        return cls(int(robot.n_joints), str(getattr(robot, "input_name", "voltage")), links)
