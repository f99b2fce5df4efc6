"""Streaming ``step`` and full-bag ``forward`` against a bare ``nn.LSTMCell`` + ``nn.Linear``.

Run: ``python -m benchmarks.model_step`` (add ``--preset lunar`` for the bigger model). Writes its
section of docs/benchmarks.md. One torch thread, inference mode, eval mode, as the service runs.
Targets: ``step`` at B=1 within 1.5× of the bare baseline, under 1 µs per session-step at B=1024.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from itertools import pairwise

import numpy as np
import torch
from torch import nn

from benchmarks.report import machine_line, markdown_table, write_section
from spectator.models import MILRewardModel, ModelConfig, NumpyStepper, build_model


class BareCSC(nn.Module):
    """The same maths as the CSC step with nothing of ours around it."""

    def __init__(self, model: MILRewardModel) -> None:
        super().__init__()
        cfg = model.config
        dims = (cfg.obs_dim, *cfg.encoder)
        self.encoder = nn.ModuleList(nn.Linear(a, b) for a, b in pairwise(dims))
        self.cell = nn.LSTMCell(cfg.encoder[-1], cfg.hidden_size)
        heads = (cfg.encoder[-1] + cfg.hidden_size, *cfg.head, 1)
        self.head = nn.ModuleList(nn.Linear(a, b) for a, b in pairwise(heads))

    def forward(
        self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        e = x
        for lin in self.encoder:
            e = torch.relu(lin(e))
        h, c = self.cell(e, (h, c))
        z = torch.cat((e, h), -1)
        for i, lin in enumerate(self.head):
            z = lin(z)
            if i < len(self.head) - 1:
                z = torch.relu(z)
        return z[:, 0], h, c


def _calibrate(fn: Callable[[], object], budget: float) -> int:
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        if time.perf_counter() - t0 > budget:
            return n
        n *= 2


def _interleaved_us(
    fns: dict[str, Callable[[], object]], *, rounds: int = 15, budget: float = 0.03
) -> dict[str, float]:
    """Best-of-``rounds`` mean time per call (µs) of each function, the functions taking
    turns within every round so that load from other processes falls on all of them alike."""
    counts = {k: _calibrate(f, budget) for k, f in fns.items()}
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(rounds):
        for key, fn in fns.items():
            n = counts[key]
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            best[key] = min(best[key], (time.perf_counter() - t0) / n * 1e6)
    return best


def run(preset: str) -> str:
    torch.set_num_threads(1)
    model = build_model(ModelConfig.from_preset("csc", preset)).eval()
    bare = BareCSC(model).eval()
    stepper = NumpyStepper.from_model(model)
    D = model.config.obs_dim
    rows = []
    with torch.inference_mode():
        for B in (1, 64, 1024):
            x = torch.randn(B, D)
            state = model.initial_state(B)
            h0, c0 = state.h.clone(), state.c.clone()
            xn = x.numpy()
            hn, cn, pn = stepper.initial_state(B)
            t = _interleaved_us(
                {
                    "model": lambda x=x, s=state: model.step(x, s),
                    "bare": lambda x=x, h=h0, c=c0: bare(x, h, c),
                    "numpy": lambda x=xn, h=hn, c=cn, p=pn: stepper.step(x, h, c, p),
                }
            )
            t_model, t_bare, t_np = t["model"], t["bare"], t["numpy"]
            rows.append(
                [
                    f"step, B={B}",
                    f"{t_model:.1f}",
                    f"{t_bare:.1f}",
                    f"{t_model / t_bare:.2f}",
                    f"{t_np:.1f}",
                    f"{t_model / B:.3f}",
                ]
            )
        B, T = 64, 100
        x = torch.randn(B, T, D)
        lengths = torch.full((B,), T)

        def bare_loop() -> None:
            h, c = torch.zeros(B, 2), torch.zeros(B, 2)
            for t in range(T):
                _, h, c = bare(x[:, t], h, c)

        t = _interleaved_us({"forward": lambda: model(x, lengths), "loop": bare_loop}, rounds=7)
        t_fwd, t_loop = t["forward"], t["loop"]
        rows.append(
            [
                f"forward, {B} bags × {T} steps",
                f"{t_fwd:.0f}",
                f"{t_loop:.0f} (bare step loop)",
                f"{t_fwd / t_loop:.2f}",
                "",
                f"{t_fwd / (B * T):.3f}",
            ]
        )
    header = [
        "call",
        "Spectator µs",
        "bare LSTMCell + Linear µs",
        "ratio",
        "NumpyStepper µs",
        "Spectator µs per session-step",
    ]
    return f"CSC Instance Space LSTM, preset `{preset}`.\n\n" + markdown_table(header, rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", action="append", choices=["toy", "nav2d", "lunar"])
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args()
    presets = args.preset or ["nav2d", "lunar"]
    body = "\n".join(run(p) for p in presets)
    np.set_printoptions(precision=3)
    text = (
        "## Model step (`python -m benchmarks.model_step`)\n\n"
        + machine_line()
        + " One torch thread, `torch.inference_mode()`, eval mode. Each time is the best of 15"
        " rounds in which the candidates take turns, so that load from other processes"
        " falls on all of them alike.\n\n" + body
    )
    print(text)
    if not args.no_write:
        write_section("model_step", text)


if __name__ == "__main__":
    main()
