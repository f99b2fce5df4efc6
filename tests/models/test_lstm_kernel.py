"""The compiled LSTM recurrence (models/lstm_kernel.py) against torch's nn.LSTM."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from spectator.models import ModelConfig, build_model, lstm_kernel


def _lstms(k: int, e: int, h: int) -> list[nn.LSTM]:
    out = []
    for _ in range(k):
        lstm = nn.LSTM(e, h, batch_first=True)
        with torch.no_grad():
            for p in lstm.parameters():
                p.mul_(3.0)  # gates well away from 0.5, so the nonlinearities matter
        out.append(lstm)
    return out


@pytest.mark.parametrize(
    ("k", "b", "t", "e", "h"), [(1, 4, 30, 5, 2), (3, 2, 7, 3, 2), (2, 3, 5, 4, 3)]
)
def test_recurrence_equals_nn_lstm_forward_and_backward(
    k: int, b: int, t: int, e: int, h: int
) -> None:
    torch.manual_seed(k * 100 + t)
    lstms = _lstms(k, e, h)
    x = torch.randn(k, b, t, e, requires_grad=True)
    h0 = torch.randn(k, h, requires_grad=True)
    c0 = torch.randn(k, h, requires_grad=True)
    weight = torch.randn(k, b, t, h)  # a loss that weighs every step's h differently

    ref = torch.stack(
        [
            lstm(x[i], (h0[i].expand(1, b, h).contiguous(), c0[i].expand(1, b, h).contiguous()))[0]
            for i, lstm in enumerate(lstms)
        ]
    )
    (ref * weight).sum().backward()
    expected = [x.grad, h0.grad, c0.grad] + [p.grad for lstm in lstms for p in lstm.parameters()]
    expected = [g.clone() for g in expected if g is not None]
    for tensor in (x, h0, c0, *(p for lstm in lstms for p in lstm.parameters())):
        tensor.grad = None

    w_ih = torch.stack([lstm.weight_ih_l0 for lstm in lstms])
    w_hh = torch.stack([lstm.weight_hh_l0 for lstm in lstms])
    bias = torch.stack([lstm.bias_ih_l0 + lstm.bias_hh_l0 for lstm in lstms])
    xg = torch.einsum("kbte,kge->kbtg", x, w_ih) + bias[:, None, None, :]
    out = lstm_kernel.lstm_recurrence(xg, w_hh, h0, c0)
    torch.testing.assert_close(out, ref, atol=1e-6, rtol=1e-5)
    (out * weight).sum().backward()
    got = [x.grad, h0.grad, c0.grad] + [p.grad for lstm in lstms for p in lstm.parameters()]
    assert len(got) == len(expected)
    for g, want in zip(got, expected, strict=True):
        assert g is not None
        torch.testing.assert_close(g, want, atol=1e-5, rtol=1e-4)


def test_model_forward_with_and_without_the_kernel_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    """A CSC model's training forward (the kernel) and its nn.LSTM forward give the same
    returns and the same gradients, padded bags included."""
    torch.manual_seed(0)
    model = build_model(ModelConfig.from_preset("csc", "nav2d"))
    model.eval()  # no dropout: both passes must see the same network
    x = torch.randn(5, 40, 2)
    lengths = torch.tensor([40, 31, 7, 1, 40])

    def run() -> tuple[torch.Tensor, list[torch.Tensor]]:
        model.zero_grad()
        out = model(x, lengths)
        (out.returns**2).sum().backward()
        return out.returns.detach(), [
            p.grad.clone() for p in model.parameters() if p.grad is not None
        ]

    calls: list[bool] = []
    real = lstm_kernel.applies
    monkeypatch.setattr(lstm_kernel, "applies", lambda *t: calls.append(True) or real(*t))
    with_kernel, grads_kernel = run()
    assert calls, "the training forward did not take the compiled recurrence"
    monkeypatch.setattr(lstm_kernel, "applies", lambda *t: False)
    plain, grads_plain = run()
    torch.testing.assert_close(with_kernel, plain, atol=1e-5, rtol=1e-5)
    assert len(grads_kernel) == len(grads_plain) == len(list(model.parameters()))
    for a, b in zip(grads_kernel, grads_plain, strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


def test_inference_and_float64_take_nn_lstm() -> None:
    model = build_model(ModelConfig.from_preset("csc", "nav2d"))
    assert lstm_kernel.applies(torch.zeros(1), torch.zeros(1))
    assert not lstm_kernel.applies(torch.zeros(1, dtype=torch.float64))
    double = model.double()
    out = double(torch.randn(2, 5, 2, dtype=torch.float64), torch.tensor([5, 3]))
    assert out.rewards.dtype == torch.float64


def test_bad_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match="xg must be"):
        lstm_kernel.lstm_recurrence(
            torch.zeros(2, 3, 7), torch.zeros(2, 8, 2), torch.zeros(2, 2), torch.zeros(2, 2)
        )
    with pytest.raises(ValueError, match="w_hh must be"):
        lstm_kernel.lstm_recurrence(
            torch.zeros(2, 3, 4, 8), torch.zeros(2, 8, 3), torch.zeros(2, 2), torch.zeros(2, 2)
        )
    with pytest.raises(ValueError, match="w_hh must be"):
        lstm_kernel.lstm_recurrence(
            torch.zeros(2, 3, 4, 8), torch.zeros(2, 8, 2), torch.zeros(2, 2), torch.zeros(1, 2)
        )
