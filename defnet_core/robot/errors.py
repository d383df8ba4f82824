"""The robot's errors: refusals before motion (SafetyError, a ValueError) and faults during it."""

from __future__ import annotations


class SafetyError(ValueError):
    """A request refused before anything moves; ``check`` names the failed check, ``value`` the value."""

    def __init__(self, check: str, value, detail: str):
        self.check = check
        self.value = value
        super().__init__(f"refused by safety check '{check}': {detail}")


class IkError(SafetyError):
    """No joint configuration within the joint limits reaches the pose (it is unreachable)."""

    def __init__(self, value, detail: str):
        super().__init__("reachability", value, detail)


class ExecutionError(RuntimeError):
    """A motion that started did not finish; the back end has been told to stop."""


class EmergencyStopped(ExecutionError):
    """The emergency stop was triggered during the motion."""


class ExecutionTimeout(ExecutionError):
    """The goal was not reached in time, or feedback stopped arriving mid-motion."""


class GripperError(RuntimeError):
    """The gripper did not answer, reported a fault or dropped the object."""
