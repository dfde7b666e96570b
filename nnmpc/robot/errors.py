"""The error every robot description and robot config check raises."""


class RobotConfigError(ValueError):
    """A robot description or robot config value is invalid; the message names the key."""
