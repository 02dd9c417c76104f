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


class OutputError(PlantError):
    """An output file or folder cannot be written; the message names the path."""
