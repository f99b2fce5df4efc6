"""What a 5-member ensemble costs a streaming step, against one model (prints only).

Run: ``python -m benchmarks.ensemble_step`` (``--preset lunar``, ``--members K``). Times
``predict_step`` (numpy in, torch inside: what a library user calls; one model's includes
the ``eval()``/``train()`` it makes around the step, which an ensemble skips when already in
eval mode), the bare torch ``step`` under ``inference_mode``, and the numpy stepper
(``NumpyStepper.from_model``: what the service steps sessions with), at B = 1 and B = 64,
one torch thread, eval mode, each figure the best of interleaved rounds.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from benchmarks.model_step import _interleaved_us
from benchmarks.report import machine_line
from spectator.models import (
    EnsembleNumpyStepper,
    EnsembleRewardModel,
    MILRewardModel,
    ModelConfig,
    NumpyStepper,
    StepState,
    build_model,
)


def _times(single: MILRewardModel, ensemble: EnsembleRewardModel, B: int) -> dict[str, float]:  # noqa: N803
    x = np.random.default_rng(0).normal(size=(B, single.config.obs_dim)).astype(np.float32)
    s1, se = single.predict_step(x)[2], ensemble.predict_step(x)[2]
    n1, ne = NumpyStepper.from_model(single), NumpyStepper.from_model(ensemble)
    st1, ste = n1.initial_state(B), ne.initial_state(B)
    assert isinstance(ne, EnsembleNumpyStepper)
    xt = torch.from_numpy(x)

    def bare(model: MILRewardModel, state: StepState) -> object:
        with torch.inference_mode():
            return model.step(xt, state)

    return _interleaved_us(
        {
            "predict_step one": lambda: single.predict_step(x, s1),
            "predict_step ensemble": lambda: ensemble.predict_step(x, se),
            "torch step one": lambda: bare(single, s1),
            "torch step ensemble": lambda: bare(ensemble, se),
            "numpy one": lambda: n1.step(x, *st1),
            "numpy ensemble": lambda: ne.step(x, *ste),
            "numpy ensemble with std": lambda: ne.step_with_std(x, *ste),
        }
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--preset", default="nav2d")
    parser.add_argument("--arch", default="csc")
    parser.add_argument("--members", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = ModelConfig.from_preset(args.arch, args.preset)
    members = []
    for k in range(args.members):
        torch.manual_seed(k)
        members.append(build_model(config).eval())
    single, ensemble = members[0], EnsembleRewardModel(members).eval()
    print(machine_line())
    print(f"{args.arch} {args.preset}, {args.members} members; µs per call (per session-step)")
    for B in (1, 64):
        times = _times(single, ensemble, B)
        for name, us in times.items():
            print(f"B={B:>3}  {name:<24} {us:8.1f} µs  ({us / B:7.2f} µs/session)")
        print(
            f"B={B:>3}  ensemble / one: predict_step "
            f"{times['predict_step ensemble'] / times['predict_step one']:.2f}x, torch step "
            f"{times['torch step ensemble'] / times['torch step one']:.2f}x, numpy "
            f"{times['numpy ensemble'] / times['numpy one']:.2f}x"
        )


if __name__ == "__main__":
    main()
