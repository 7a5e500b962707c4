"""One exception tree for the whole project: catch ``RigError`` to catch them all."""


class RigError(Exception):
    """Base of every error this project raises on purpose.

    ``exit_status``: what the command line exits with when one ends a command (rig.cli.main).
    """

    exit_status: int = 3  # a runtime error


class ConfigError(RigError, ValueError):
    """A configuration value or command-line option is invalid."""

    exit_status = 2  # usage


class PlantError(RigError, RuntimeError):
    """The plant FMU refused a call or could not be built or loaded."""


class ProtocolError(RigError, ValueError):
    """A CAN frame does not fit the rig's protocol (unknown ID, wrong length).

    ``reason`` is a short, stable name for counting rejected frames by cause.
    """

    reason: str = "invalid"


class FrameLengthError(ProtocolError):
    """A frame has fewer or more data bytes than its mapping (CiA 301 EMCY 0x8210 / 0x8220)."""

    def __init__(self, message: str, *, expected: int, got: int) -> None:
        super().__init__(message)
        self.expected, self.got = expected, got
        self.reason = "too short" if got < expected else "too long"


class BusError(RigError, OSError):
    """A CAN bus could not be opened, configured or used."""


class LogFormatError(RigError, ValueError):
    """A log file is corrupt, truncated beyond recovery, or not a dip-rig MCAP log."""
