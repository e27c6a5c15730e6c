"""The architectures: shapes, receptive field, presets' sizes, stateful stepping."""

from __future__ import annotations

import pytest
import torch

from pluto.export import models
from pluto.runtime.errors import ConfigError


@pytest.mark.parametrize("name", models.WINDOW_MODELS)
def test_window_models_map_b_t_3_to_b_1_2(name: str) -> None:
    model = models.build(name)
    assert model(torch.randn(5, 100, 3)).shape == (5, 1, 2)


def test_tcn_receptive_field_and_default_size() -> None:
    tcn = models.TCN()
    assert tcn.receptive_field == 1 + 2 * 2 * 31 == 125
    assert models.count_parameters(tcn) < 64_000  # int8 flash far below 256 KB
    paper = models.build("tcn", "paper")
    assert len(paper.blocks) == 4
    assert 1.3e6 < models.count_parameters(paper) < 1.5e6
    assert paper.receptive_field >= 100


def test_tcn_refuses_receptive_field_below_window() -> None:
    with pytest.raises(ConfigError, match="receptive field"):
        models.TCN(kernel_size=2, dilations=(1, 2), window_samples=100)


def test_tcn_is_causal() -> None:
    """Changing the last sample changes only the output at the last time step."""
    tcn = models.TCN().eval()
    x = torch.randn(1, 100, 3)
    y = x.clone()
    y[0, -1] += 1.0
    fx, fy = tcn.features(x), tcn.features(y)
    assert torch.equal(fx[:, :, :-1], fy[:, :, :-1])
    assert not torch.equal(fx[:, :, -1], fy[:, :, -1])


def test_tcn_sees_its_whole_window() -> None:
    tcn = models.TCN().eval()
    x = torch.randn(1, 100, 3)
    y = x.clone()
    y[0, 0] += 1.0
    assert not torch.equal(tcn(x), tcn(y))


def test_logit_lstm_step_equals_sequence_forward() -> None:
    torch.manual_seed(0)
    lstm = models.LogitLSTM().eval()
    seq = torch.randn(1, 9, 2)
    h, c = lstm.zero_state()
    outs = []
    for t in range(seq.shape[1]):
        out, h, c = lstm.step(seq[:, t], h, c)
        outs.append(out)
    ref, (h_ref, c_ref) = lstm(seq)
    assert torch.allclose(torch.stack(outs, 1), ref, atol=1e-6)
    assert torch.allclose(h, h_ref, atol=1e-6) and torch.allclose(c, c_ref, atol=1e-6)


def test_settings_roundtrip_and_bad_names() -> None:
    s = models.settings_for("tcn", "paper")
    assert models.settings_from_dict("tcn", models.settings_to_dict(s)) == s
    with pytest.raises(ConfigError, match="expected one of"):
        models.settings_for("transformer")
    with pytest.raises(ConfigError, match="no field"):
        models.settings_for("tcn", width=3)
    with pytest.raises(ConfigError, match="channels"):
        models.TCNSettings(channels=0)


@pytest.mark.parametrize(("kernel_size", "dilations", "t"), [
    (3, (1, 2, 4, 8, 16), 100), (3, (1, 2, 4, 8, 16), 77), (5, (1, 2, 4, 8), 100),
    (4, (2, 4, 8, 16), 100), (10, (1, 3, 9), 60),
])
def test_tcn_last_logits_equal_forward_and_its_gradients(kernel_size: int,
                                                          dilations: tuple[int, ...],
                                                          t: int) -> None:
    torch.manual_seed(1)
    tcn = models.TCN(channels=8, kernel_size=kernel_size, dilations=dilations, window_samples=t)
    x = torch.randn(6, t, 3)
    full, fast = tcn(x), tcn.last_logits(x)
    assert torch.allclose(full, fast, atol=1e-5)
    g_full = torch.autograd.grad(full.sum(), list(tcn.parameters()))
    g_fast = torch.autograd.grad(fast.sum(), list(tcn.parameters()))
    assert all(torch.allclose(a, b, atol=1e-4) for a, b in zip(g_full, g_fast, strict=True))


def test_tcn_last_logits_fall_back_when_dilations_do_not_nest() -> None:
    tcn = models.TCN(channels=4, kernel_size=9, dilations=(1, 3, 4), window_samples=50)
    x = torch.randn(2, 50, 3)
    assert torch.equal(tcn(x), tcn.last_logits(x))
