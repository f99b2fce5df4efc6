"""SB3 DQN env-steps/s on the Key task with rewards over HTTP against in-process rewards.

Run: ``python -m benchmarks.client_throughput`` (``--steps-1 N --steps-8 N --rounds R`` to
change the budget). Writes its section of docs/benchmarks.md.

Remote: a real ``spectator serve`` (one uvicorn worker, memory store) on 127.0.0.1 serving
a Key CSC model (the shipped ``models/checkpoints/key-csc`` if there is one, else a freshly
built untrained one: the maths per step is the same), reached through
:class:`spectator.client.RemoteReward` for one environment and
:class:`spectator.client.sb3.VecRemoteReward` (one ``POST /v1/steps`` per vector step) for
eight. Local: ``spectator.training.LocalReward`` in each environment of a ``DummyVecEnv``. Both
learn with the same DQN (the settings of Early et al. 2022, appendix F: layers 256-128-64,
buffer 5e4, batch 128, lr 1e-3, γ 0.99, Polyak 5e-3; SB3's ``train_freq=4``), one torch
thread. Configurations run in interleaved rounds (local, remote, local, …) so that drift in
the machine's other load falls on both alike; the table gives medians. Targets: remote ≥ 0.6×
local with one env, ≥ 0.85× with eight.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from statistics import median
from typing import Any

import httpx
import torch

from benchmarks.report import machine_line, markdown_table, write_section

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "models" / "checkpoints" / "key-csc"


def _checkpoint_dir(scratch: Path) -> tuple[Path, Path, str]:
    """(models dir to serve, the key-csc checkpoint file, what it is)."""
    from spectator.models import ModelConfig, build_model, load_checkpoint, save_checkpoint

    shipped = sorted(SHIPPED.glob("v*.safetensors"))
    if shipped:
        try:
            load_checkpoint(shipped[-1])
            return SHIPPED, shipped[-1], f"shipped `{shipped[-1].relative_to(ROOT)}`"
        except Exception as exc:  # a checkpoint being rewritten: fall back, and say so
            print(f"shipped checkpoint unusable ({exc}); using an untrained one", file=sys.stderr)
    torch.manual_seed(0)
    model = build_model(ModelConfig.from_preset("csc", "nav2d", obs_names=("x", "y")))
    path = scratch / "key-csc" / "v1.safetensors"
    save_checkpoint(model.eval(), path, task="key")
    return scratch, path, "freshly built untrained nav2d CSC (no shipped key-csc)"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Server:
    """``spectator serve`` in its own process group, stopped by its own PID."""

    def __init__(self, models_dir: Path, log: Path) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = {k: v for k, v in os.environ.items() if not k.startswith("SPECTATOR_")}
        env["SPECTATOR_POLL_INTERVAL_S"] = "0"
        cmd = [
            sys.executable,
            "-m",
            "spectator.cli",
            "serve",
            "--models",
            str(models_dir),
            "--port",
            str(self.port),
        ]
        self.log = log.open("wb")
        self.proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            env=env,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited with {self.proc.returncode}: see {log}")
            try:
                if httpx.get(self.url + "/readyz", timeout=1).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        self.stop()
        raise RuntimeError(f"the server did not become ready: see {log}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self.log.close()


def _dqn(venv: Any) -> Any:
    from stable_baselines3 import DQN

    return DQN(
        "MlpPolicy",
        venv,
        policy_kwargs={"net_arch": [256, 128, 64]},
        buffer_size=50_000,
        batch_size=128,
        learning_rate=1e-3,
        gamma=0.99,
        tau=5e-3,
        exploration_initial_eps=1.0,
        exploration_final_eps=0.05,
        learning_starts=500,
        train_freq=4,
        seed=0,
        device="cpu",
        verbose=0,
    )


def _steps_per_s(make_venv: Callable[[], Any], steps: int) -> float:
    venv = make_venv()
    try:
        model = _dqn(venv)
        model.learn(1_000)  # past learning_starts: every timed step includes training
        start = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        return steps / (time.perf_counter() - start)
    finally:
        venv.close()


def run(steps_1: int, steps_8: int, rounds: int) -> str:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from spectator.client import RemoteReward
    from spectator.client.sb3 import VecRemoteReward
    from spectator.tasks.registry import make_env
    from spectator.training import LocalReward

    torch.set_num_threads(1)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        scratch = Path(tmp)
        models_dir, checkpoint, what = _checkpoint_dir(scratch)
        server = _Server(models_dir, scratch / "server.log")
        try:
            url = server.url

            def local(n: int) -> Callable[[], Any]:
                return lambda: DummyVecEnv(
                    [lambda: LocalReward(make_env("key"), checkpoint) for _ in range(n)]
                )

            configs: list[tuple[str, int, float, Callable[[], Any], Callable[[], Any]]] = [
                (
                    "1 env: `RemoteReward` in a `DummyVecEnv`",
                    steps_1,
                    0.6,
                    local(1),
                    lambda: DummyVecEnv(
                        [lambda: RemoteReward(make_env("key"), "key-csc", url=url)]
                    ),
                ),
                (
                    "8 envs: `VecRemoteReward` (one `POST /v1/steps` per vector step)",
                    steps_8,
                    0.85,
                    local(8),
                    lambda: VecRemoteReward(
                        DummyVecEnv([lambda: make_env("key")] * 8), "key-csc", url=url
                    ),
                ),
            ]
            results: dict[str, tuple[list[float], list[float]]] = {c[0]: ([], []) for c in configs}
            for r in range(rounds):
                for name, steps, _, make_local, make_remote in configs:
                    results[name][0].append(_steps_per_s(make_local, steps))
                    results[name][1].append(_steps_per_s(make_remote, steps))
                    print(
                        f"round {r + 1}/{rounds} {name}: local {results[name][0][-1]:.0f}, "
                        f"remote {results[name][1][-1]:.0f} env-steps/s",
                        file=sys.stderr,
                    )
        finally:
            server.stop()
    load_after = os.getloadavg()
    rows = []
    for name, steps, target, *_ in configs:
        loc, rem = median(results[name][0]), median(results[name][1])
        # Each round's ratio compares runs made minutes apart; their median is the figure.
        ratio = median(b / a for a, b in zip(*results[name], strict=True))
        rows.append(
            [
                name,
                f"{steps}",
                f"{loc:.0f}",
                f"{rem:.0f}",
                f"{ratio:.2f}×",
                f"≥ {target}×",
                "met" if ratio >= target else "**missed**",
                " / ".join(f"{b / a:.2f}" for a, b in zip(*results[name], strict=True)),
            ]
        )
    table = markdown_table(
        [
            "configuration",
            "timed env steps",
            "local env-steps/s",
            "HTTP env-steps/s",
            "HTTP / local (median of rounds)",
            "target",
            "",
            "per round",
        ],
        rows,
    )
    after = ", ".join(f"{x:.1f}" for x in load_after)
    return f"""## Client throughput (`python -m benchmarks.client_throughput`)

{machine_line(load_before)} Load average after the run: {after}; the
server, the agent and the machine's other work compete for the same 2 cores.

SB3 DQN (the settings of Early et al. 2022, appendix F: 256-128-64, buffer 5e4, batch 128, lr 1e-3,
γ 0.99, Polyak 5e-3, `train_freq=4`, one torch thread) learning on the Key task, after 1,000 warm-up
steps; medians of {rounds} interleaved rounds. Local: `spectator.training.LocalReward` (torch,
in-process) in each environment of a `DummyVecEnv`. HTTP: a real `spectator serve` (one uvicorn
worker, memory store) on 127.0.0.1 with the {what}. Each state's request is written to its socket as
soon as the state is known and its answer read only after the environment has stepped (no thread:
see `client/pending_call.py`), so the server works while the agent computes. With eight environments
the local baseline steps the model once per environment (eight torch calls per vector step, as
`LocalReward` in a `DummyVecEnv` does), while the server steps all eight in one call in its own
process, on the other core: that is why HTTP can come out ahead there.

{table}"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps-1", type=int, default=6_000, help="timed steps, one env")
    parser.add_argument("--steps-8", type=int, default=20_000, help="timed steps, 8 envs")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--no-write", action="store_true", help="print, do not write the docs")
    args = parser.parse_args()
    section = run(args.steps_1, args.steps_8, args.rounds)
    print(section)
    if not args.no_write:
        write_section("client_throughput", section)


if __name__ == "__main__":
    main()
