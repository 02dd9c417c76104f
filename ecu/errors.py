"""ECU error hierarchy: one base, a few specific subclasses."""

from __future__ import annotations


class EcuError(Exception):
    """Base of every error the ECU package raises on purpose."""


class ConfigError(EcuError):
    """An ECU parameter file or parameter value is invalid (message names the key)."""
