"""Export: torch models and training, ONNX fp32/int8, the MCU payload and model report.

Uses recordings/ (training windows) and runtime/ (the payload format the
firmware loads). torch is imported only inside this package's functions;
:func:`require_train_extra` turns its absence into one line saying what to install.
"""

from __future__ import annotations

import importlib

from pluto.runtime.errors import PlutoError

TRAIN_EXTRA = ("torch", "onnx", "onnxruntime")


def require_train_extra(command: str) -> None:
    """Raise :class:`PlutoError` naming the ``train`` extra if one of its modules is missing."""
    for name in TRAIN_EXTRA:
        try:
            importlib.import_module(name)
        except ImportError:
            raise PlutoError(
                f"{command} needs {name}, which is not installed; install the 'train' extra: "
                "pip install -e '.[train]'"
            ) from None
