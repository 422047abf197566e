"""The errors of the drive client, without canopen: the CLI reports them as one line
(``realtime.cli.main``) and must not pay for importing canopen to do so. Every message names the
drive (name and node id) and what failed."""

from __future__ import annotations


class DriveError(Exception):
    """A drive did not do what was asked; the message names the drive."""

    def __init__(self, message: str, node_id: int) -> None:
        super().__init__(message)
        self.node_id = node_id


class DriveTimeoutError(DriveError, TimeoutError):
    """Something awaited from the drive did not come in time."""


class DriveFaultError(DriveError):
    """The drive is (or went) in FAULT."""

    def __init__(self, message: str, node_id: int, error_code: int | None) -> None:
        super().__init__(message, node_id)
        self.error_code = error_code


class DriveConfigError(DriveError):
    """The drive does not match the configuration (device type, encoder …)."""
