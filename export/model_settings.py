"""Detector sizes: one frozen settings dataclass per architecture and the two presets of each.

``"default"`` fits a Cortex-M class MCU at 10 Hz (TCN: C=32, k=3, dilations
1…16, receptive field 125, 28 450 weights → ≈ 28 KB int8 flash, ≤ 4 KB per
int8 activation tensor ``[32, 100]``); ``"paper"`` is close to the paper's
training table (TCN 1.41 M weights in 4 blocks, C=200, k=5, RF 121; CNN
2.7 M in 5 blocks; LSTM 1.85 M in 4 layers; LogitLSTM 40 k in 3 layers).
Validated at construction (:class:`ConfigError`). No torch here: settings can
be read and checked without it; :mod:`pluto.export.models` builds the modules.
"""

from __future__ import annotations

from dataclasses import dataclass

from pluto.runtime.errors import ConfigError

NUM_CLASSES = 2
IN_CHANNELS = 3


def _check_positive(owner: str, **values: int) -> None:
    for name, value in values.items():
        if not isinstance(value, int) or value < 1:
            raise ConfigError(f"{owner}.{name}={value!r}: expected an int >= 1")


@dataclass(frozen=True)
class TCNSettings:
    """TCN size: ``channels`` C per block, ``kernel_size`` k, one block per dilation."""

    channels: int = 32
    kernel_size: int = 3
    dilations: tuple[int, ...] = (1, 2, 4, 8, 16)
    in_channels: int = IN_CHANNELS
    num_classes: int = NUM_CLASSES

    def __post_init__(self) -> None:
        _check_positive("TCNSettings", channels=self.channels, kernel_size=self.kernel_size,
                        in_channels=self.in_channels, num_classes=self.num_classes)
        if not self.dilations or any(not isinstance(d, int) or d < 1 for d in self.dilations):
            raise ConfigError(f"TCNSettings.dilations={self.dilations!r}: expected ints >= 1")

    @property
    def receptive_field(self) -> int:
        """Samples that influence the last output: ``1 + 2·(k-1)·Σd``."""
        return 1 + 2 * (self.kernel_size - 1) * sum(self.dilations)


@dataclass(frozen=True)
class CNNSettings:
    """CNN baseline: one [Conv1d → ReLU → MaxPool(2)] block per entry of ``channels``."""

    channels: tuple[int, ...] = (16, 32, 32)
    kernel_size: int = 5
    hidden: int = 32
    in_channels: int = IN_CHANNELS
    num_classes: int = NUM_CLASSES

    def __post_init__(self) -> None:
        _check_positive("CNNSettings", kernel_size=self.kernel_size, hidden=self.hidden,
                        in_channels=self.in_channels, num_classes=self.num_classes)
        if not self.channels or any(not isinstance(c, int) or c < 1 for c in self.channels):
            raise ConfigError(f"CNNSettings.channels={self.channels!r}: expected ints >= 1")


@dataclass(frozen=True)
class LSTMSettings:
    """Stacked LSTM baseline on the raw window: ``num_layers`` × ``hidden``."""

    hidden: int = 32
    num_layers: int = 2
    in_channels: int = IN_CHANNELS
    num_classes: int = NUM_CLASSES

    def __post_init__(self) -> None:
        _check_positive("LSTMSettings", hidden=self.hidden, num_layers=self.num_layers,
                        in_channels=self.in_channels, num_classes=self.num_classes)


@dataclass(frozen=True)
class LogitLSTMSettings:
    """Pluto stage 2: LSTM over the TCN's logits, ``num_layers`` × ``hidden``."""

    hidden: int = 16
    num_layers: int = 2
    num_classes: int = NUM_CLASSES

    def __post_init__(self) -> None:
        _check_positive("LogitLSTMSettings", hidden=self.hidden, num_layers=self.num_layers,
                        num_classes=self.num_classes)


ModelSettings = TCNSettings | CNNSettings | LSTMSettings | LogitLSTMSettings

DEFAULT_TCN = TCNSettings()
PAPER_TCN = TCNSettings(channels=200, kernel_size=5, dilations=(1, 2, 4, 8))
DEFAULT_CNN = CNNSettings()
PAPER_CNN = CNNSettings(channels=(64, 128, 256, 512, 512), kernel_size=5, hidden=1024)
DEFAULT_LSTM = LSTMSettings()
PAPER_LSTM = LSTMSettings(hidden=256, num_layers=4)
DEFAULT_LOGIT_LSTM = LogitLSTMSettings()
PAPER_LOGIT_LSTM = LogitLSTMSettings(hidden=44, num_layers=3)

PRESETS: dict[str, dict[str, ModelSettings]] = {
    "tcn": {"default": DEFAULT_TCN, "paper": PAPER_TCN},
    "cnn": {"default": DEFAULT_CNN, "paper": PAPER_CNN},
    "lstm": {"default": DEFAULT_LSTM, "paper": PAPER_LSTM},
    "logit_lstm": {"default": DEFAULT_LOGIT_LSTM, "paper": PAPER_LOGIT_LSTM},
}
