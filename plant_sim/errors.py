"""Errors raised by the plant simulator: one base, a few specific kinds, one clear line each."""

from __future__ import annotations


class PlantError(Exception):
    """Base of every error the plant simulator raises on purpose."""


class ConfigError(PlantError):
    """A truck or scenario file (or parameter) is invalid; the message names what and where."""
