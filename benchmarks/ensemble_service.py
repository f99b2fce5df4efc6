"""A served 5-member ensemble's step against a single model's, on one server, same run.

Run: ``python -m benchmarks.ensemble_service [--members 5] [--rounds 5] [--quick]``. Writes
the ``ensemble_service`` section of docs/benchmarks.md (not with ``--quick``).

One ``spectator serve`` process (one uvicorn worker, pinned to CPU 0; clients on CPU 1)
serves ``key-csc`` (one nav2d-size CSC, as ``python -m benchmarks.service``) and
``key-ens-csc`` (K members of that size, built with their own seeds: timing does not depend
on what the weights learnt). Interleaved rounds, so the machine's other load falls on both
alike:

1. sequential one-step requests on one keep-alive connection (``POST
   /v1/sessions/{id}/steps``): p50 latency, what one agent waiting on its reward sees;
2. ``POST /v1/steps`` with 64 environments a request over 8 connections: env-steps/s, where
   the model's arithmetic is most of the server's work.

Issue 20's target: a K = 5 served step costs at most 2× a single model's.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
from pathlib import Path

from benchmarks.report import machine_line, markdown_table, write_section
from benchmarks.service import Server, _vector_load
from benchmarks.service_load import sequential
from benchmarks.service_report import ms

TARGET = 2.0
MODELS = ("key-csc", "key-ens-csc")


def _models_dir(members: int) -> Path:
    import torch

    from spectator.models import EnsembleRewardModel, ModelConfig, build_model, save_checkpoint

    root = Path(tempfile.mkdtemp(prefix="spectator-bench-ens-"))
    config = ModelConfig.from_preset("csc", "nav2d", obs_names=("x", "y"))
    built = []
    for seed in range(members):
        torch.manual_seed(seed)
        built.append(build_model(config).eval())
    save_checkpoint(built[0], root / "key-csc" / "v1.safetensors", task="key")
    save_checkpoint(EnsembleRewardModel(built), root / "key-ens-csc" / "v1.safetensors", task="key")
    return root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--members", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="short, printed only")
    args = parser.parse_args()
    n_seq, duration, procs = (300, 1.0, 2) if args.quick else (1000, 2.0, 4)
    rounds = 1 if args.quick else args.rounds
    load = os.getloadavg()
    server = Server("spectator", _models_dir(args.members))
    p50: dict[str, list[float]] = {m: [] for m in MODELS}
    rate: dict[str, list[float]] = {m: [] for m in MODELS}
    errors = dict.fromkeys(MODELS, 0)
    try:
        sids = {m: server.sessions(1, m)[0] for m in MODELS}
        t = dict.fromkeys(MODELS, 0)
        for r in range(rounds):
            print(f"round {r + 1}/{rounds}", flush=True)
            for m in MODELS:
                result = sequential(server.spec(), sids[m], n=n_seq, start=t[m])
                t[m] += n_seq + 200
                p50[m].append(ms(result.latencies, 50))
                errors[m] += result.errors
                vector = _vector_load(server, 8, 64, procs, duration, model=m)
                rate[m].append(vector.rate * 64)
                errors[m] += vector.errors
    finally:
        server.stop()
    single, ens = MODELS
    seq_ratio = statistics.median(a / b for a, b in zip(p50[ens], p50[single], strict=True))
    vec_ratio = statistics.median(a / b for a, b in zip(rate[single], rate[ens], strict=True))
    rows = [
        [
            f"`{m}`" + (f" ({args.members} members)" if m == ens else " (one model)"),
            f"{statistics.median(p50[m]):.3f}",
            f"{statistics.median(rate[m]):,.0f}",
            str(errors[m]),
        ]
        for m in MODELS
    ]
    verdict = "met" if max(seq_ratio, vec_ratio) <= TARGET else "missed"
    body = (
        "## Served ensemble step (`python -m benchmarks.ensemble_service`)\n\n"
        f"{machine_line(load)}\n\n"
        f"One server (one uvicorn worker on CPU 0, clients on CPU 1) serving both models; "
        f"{rounds} interleaved rounds, medians over rounds. Sequential: {n_seq} one-step "
        "requests a round on one keep-alive connection. Vector: `POST /v1/steps` with 64 "
        f"environments a request, 8 connections from {procs} processes, {duration:g} s a "
        "round.\n\n"
        + markdown_table(["model", "sequential p50 ms", "vector env-steps/s", "errors"], rows)
        + f"\nCost of the ensemble's step over the single model's (median of the per-round "
        f"ratios): sequential latency {seq_ratio:.2f}×, vector throughput {vec_ratio:.2f}× "
        f"(target ≤ {TARGET:g}×: {verdict}).\n"
    )
    print(body)
    if not args.quick:
        write_section("ensemble_service", body)


if __name__ == "__main__":
    main()
