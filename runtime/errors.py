"""The project's error hierarchy.

Every error the toolchain raises on bad input derives from :class:`PlutoError`
and carries a one-line message that says what to fix: the file, the line, the
field and the expected value. It lives on the ground floor (``runtime/``) so
every layer can raise it without an upward import.
"""

from __future__ import annotations


class PlutoError(Exception):
    """Base class of every error the toolchain raises deliberately."""


class RecordingFormatError(PlutoError):
    """A recording file or folder does not follow the Pluto dataset format.

    ``problems`` holds every problem found (``str(problem)`` is one line); the
    message is the first one plus a count of the rest.
    """

    def __init__(self, message: str, problems: list[object] | None = None) -> None:
        super().__init__(message)
        self.problems: list[object] = list(problems) if problems else []


class ModelArtifactError(PlutoError):
    """A model file, payload or manifest is missing, corrupt or of another version."""


class LinkError(PlutoError):
    """A bus or serial link failed (disconnect, garbled frames beyond recovery)."""


class ConfigError(PlutoError):
    """A settings value is out of its documented range."""
