"""Settings of the int8 post-training quantisation (validated once, at construction).

Owns :class:`QuantizeSettings` and :data:`DEFAULT_QUANTIZE`, read by the
calibration reader (:mod:`pluto.export.int8_calibration`), the scale
alignment (:mod:`pluto.export.scale_alignment`) and the driver
(:mod:`pluto.export.quantize`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pluto.runtime.errors import ConfigError

CALIBRATION_METHODS = ("minmax", "entropy", "percentile")
INPUT_HEADROOM = 1.5  # the input range: 1.5 × the calibrated one (bench/int8_saturation.py)


@dataclass(frozen=True)
class QuantizeSettings:
    """PTQ settings, validated at construction (raises :class:`ConfigError`).

    ``calibrate_method`` "percentile" keeps the ``percentile`` range of |x| (the
    default: "minmax" spends the 8 bits on rare peaks, percentile compresses the
    logits of rare extreme windows; bench/RESULTS.md has both measured);
    ``max_calibration_windows``
    (0 = all) subsamples evenly; ``stride_batches`` of ``batch_windows`` per
    collection round bound the calibrator's memory; ``requant_grid_bits`` K of the
    conv/dense 2^-K grid (16: float32 exact for |out| < 256); ``add_grid_bits``
    0 = per Add; ``align`` False keeps ORT's raw scales (then ORT and the payload
    differ near ties, and the input range stays the calibrated one).

    ``input_headroom``: the model input's int8 range is the calibrator's
    (percentile) range widened ``headroom`` times, symmetric about 0 (zero
    point 0); None keeps the calibrated range. The
    calibration windows are synthetic; real head motion reaches further
    (faster translations), and an input clamped at ±127 changes the window the
    network sees — the int8 and fp32 detectors then part ways
    (``bench/int8_saturation.py`` measures the input and activation saturation
    and the fp32-vs-int8 label agreement on real recordings). The price is
    resolution: each input step is ``range / 127``. The default, 1.5, keeps
    50 % headroom beyond the synthetic calibration range: on the real
    ClassyGlass head-IMU recordings it was the smallest factor of those
    measured (1.25, 1.5, 2) that left no input value clamped, at a small cost
    in fp32-vs-int8 agreement (bench/RESULTS.md, "int8 on real motion")."""

    calibrate_method: str = "percentile"
    percentile: float = 99.9
    max_calibration_windows: int = 8192
    batch_windows: int = 64
    stride_batches: int = 16
    requant_grid_bits: int = 16
    add_grid_bits: int = 0
    align: bool = True
    input_headroom: float | None = INPUT_HEADROOM

    def __post_init__(self) -> None:
        if self.calibrate_method not in CALIBRATION_METHODS:
            raise ConfigError(f"QuantizeSettings.calibrate_method={self.calibrate_method!r}: "
                              f"expected one of {CALIBRATION_METHODS}")
        if self.max_calibration_windows < 0 or min(self.batch_windows, self.stride_batches) < 1:
            raise ConfigError("QuantizeSettings: max_calibration_windows >= 0, batch_windows "
                              "and stride_batches >= 1 expected")
        if not 50 < self.percentile <= 100:
            raise ConfigError(f"QuantizeSettings.percentile={self.percentile}: expected (50, 100]")
        if self.input_headroom is not None and not (
                math.isfinite(self.input_headroom) and self.input_headroom >= 1.0):
            raise ConfigError(f"QuantizeSettings.input_headroom={self.input_headroom}: "
                              "expected None or a finite factor >= 1")
        if not 1 <= self.requant_grid_bits <= 16 or not 0 <= self.add_grid_bits <= 16:
            raise ConfigError("QuantizeSettings: grid bits expected in 1..16 (add: 0 = auto)")


DEFAULT_QUANTIZE = QuantizeSettings()
