"""Fixtures: a real int8 bundle (random weights, the payload format's real loader) and a short
stretch of the small synthetic set's test subject as interrupt samples + tracker arrivals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pluto.firmware_sim import inputs
from pluto.runtime import payload_format as pf
from tests.runtime.conftest import tiny_payload


@pytest.fixture(scope="session")
def bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An artefact folder ``load_bundle`` accepts: a 100-sample window network."""
    out = tmp_path_factory.mktemp("bundle")
    payload = tiny_payload(np.random.default_rng(5), t=100)  # seed 5: both classes occur
    (out / "detector_int8.bin").write_bytes(pf.encode_payload(payload))
    tin, tout = payload.tensors[payload.input_tensor], payload.tensors[payload.output_tensor]
    manifest = {"format": pf.MANIFEST_FORMAT, "payload": "payload",
                "artifacts": {"payload": pf.artifact_entry(out / "detector_int8.bin")},
                "input": {"quantization": {"scale": tin.scale, "zero_point": tin.zero_point}},
                "output": {"quantization": {"scale": tout.scale,
                                            "zero_point": tout.zero_point}},
                "layers": [{"name": la.name} for la in payload.layers]}
    (out / pf.MANIFEST).write_text(json.dumps(manifest))
    pf.load_bundle(out)
    return out


@pytest.fixture(scope="session")
def recording(small_set: Path) -> inputs.RecordingInput:
    """The first 12 s of the small set's test subject (6000 samples)."""
    return inputs.load_recording(small_set, seconds=12.0)
