"""Pluto: motion detection and inertial navigation toolchain for a VR headset.

Subpackages, in the order data flows (see the README's architecture section):
``pluto.recordings`` (dataset format, synthetic generator, labels) and
``pluto.runtime`` (the firmware's logic). This module stays light: importing
any subpackage imports it first.
"""

from pluto.runtime.errors import (
    ConfigError,
    LinkError,
    ModelArtifactError,
    PlutoError,
    RecordingFormatError,
)

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "LinkError",
    "ModelArtifactError",
    "PlutoError",
    "RecordingFormatError",
    "__version__",
]
