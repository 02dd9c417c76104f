"""Errors raised by the CAN interface package.

One base class, :class:`CanInterfaceError`, so a command can end any failure here as
one clear line. Decoding never raises: bad frames are counted, not thrown.
"""

from __future__ import annotations


class CanInterfaceError(Exception):
    """Base class of every error raised by :mod:`dbc`."""


class DbcError(CanInterfaceError):
    """The DBC file is missing, unparsable or breaks one of the codec's layout rules."""


class EncodeError(CanInterfaceError):
    """A value cannot be put in a frame (NaN, a missing required value, a bad counter or mode)."""


class SubscriptionError(CanInterfaceError):
    """A decoder was asked for an unknown message, or for simulation truth without permission."""


class BusConfigError(CanInterfaceError):
    """The bus cannot be opened as configured (bad interface, non-loopback host, no broker)."""


class BrokerError(CanInterfaceError):
    """The local python-can-remote broker did not start or did not accept connections."""


class CandumpError(CanInterfaceError):
    """A candump log that cannot be read: the file, the line and what is wrong with it."""
