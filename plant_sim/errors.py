"""Errors raised by the plant simulator: one base, a few specific kinds, one clear line each."""

from __future__ import annotations


class PlantError(Exception):
    """Base of every error the plant simulator raises on purpose."""


class ConfigError(PlantError):
    """A truck or scenario file (or parameter) is invalid; the message names what and where."""


class FieldError(ConfigError):
    """One parameter field is out of range: ``owner.key problem``.

    Kept apart so a file loader can put the file's own section name in front
    (``propshaft.stiffness_nm_per_rad``) instead of the parameter class's
    (``shaft.stiffness_nm_per_rad``).
    """

    def __init__(self, owner: str, key: str, problem: str) -> None:
        super().__init__(f"{owner}.{key} {problem}")
        self.key = key
        self.problem = problem


class InitialSlipError(ConfigError):
    """The clutch cannot hold the steady motion a plant is asked to start in.

    Carries the numbers so a scenario can say which of its keys to change.
    """

    def __init__(self, capacity_nm: float, torque_nm: float) -> None:
        super().__init__(
            f"initial clutch capacity {capacity_nm:.0f} Nm cannot hold the initial "
            f"steady torque {torque_nm:.0f} Nm: start with a larger clutch request"
        )
        self.capacity_nm = capacity_nm
        self.torque_nm = torque_nm


class OutputError(PlantError):
    """An output file or folder cannot be written; the message names the path."""
