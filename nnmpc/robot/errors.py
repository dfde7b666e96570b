"""The error every robot description and robot config check raises."""

from nnmpc.errors import UserError


class RobotConfigError(UserError, ValueError):
    """A robot description or robot config value is invalid; the message names the key."""
