"""The retraining demonstration of docs/guide/retraining.md, end to end over HTTP.

Run ``python -m experiments.retrain_demo`` (or ``experiments/scripts/retrain_demo.sh``). It

1. serves the shipped ``key-csc`` (``spectator serve``, a label store of its own);
2. measures the served reward MSE against the *changed* oracle
   (:class:`experiments.changed_key.ExtendedKeyOracle`: a second treasure room) on held-out
   agent trajectories, and on the base test split (where the oracle did not change);
3. opens a session on v1 that stays open throughout;
4. labels agent trajectories with the changed oracle plus a rater's noise and submits them
   through the API: most by ``POST /v1/labels``, some by streaming a ``record: true``
   session and ``POST /v1/sessions/{id}/label``;
5. runs ``spectator retrain`` (the commands are printed): a fine-tuning dry run (which
   cannot learn the new room), then ``--from-scratch``, which passes the gate, publishes v2
   and asks the server to reload;
6. measures again: new requests get v2, the open session is still on v1;
7. then submits labels from a world where the treasure *moved* and retrains on those: the
   gate refuses, because they contradict the base data.

Everything it measured goes to ``<out>/results.json`` (default ``data/retrain-demo/``,
git-ignored) and a markdown table on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from numpy.typing import NDArray

from experiments.changed_key import (
    EXTENDED_WIDTH,
    MOVED_TREASURE,
    NEW_ROOM,
    ExtendedKeyOracle,
    MovedKeyOracle,
    agent_rollouts,
    noisy_returns,
)
from spectator.models import read_checkpoint
from spectator.tasks.nav_layout import TREASURE
from spectator.tasks.nav_oracles import KeyOracle
from spectator.training.datasets import load_dataset, split_indices

__all__ = ["main"]

MODEL = "key-csc"


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Server:
    def __init__(self, models: Path, labels: str, log: Path) -> None:
        self.url = f"http://127.0.0.1:{_free_port()}"
        env = {k: v for k, v in os.environ.items() if not k.startswith("SPECTATOR_")}
        env |= {"SPECTATOR_LABEL_STORE": labels, "SPECTATOR_POLL_INTERVAL_S": "5"}
        port = self.url.rsplit(":", 1)[1]
        cmd = [sys.executable, "-m", "spectator.cli", "serve", "--models", str(models)]
        with log.open("ab") as out:
            self.proc = subprocess.Popen(
                [*cmd, "--port", port], env=env, stdout=out, stderr=subprocess.STDOUT
            )
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{self.url}/readyz", timeout=1).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        self.stop()
        raise RuntimeError(f"the server did not become ready; see {log}")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)


def _served(http: httpx.Client, trajectories: NDArray[np.float32]) -> tuple[NDArray[Any], int]:
    """Rewards (N, T) from ``POST /v1/rewards`` (in chunks under the body limit), version."""
    out, version = [], 0
    for start in range(0, len(trajectories), 100):
        chunk = trajectories[start : start + 100]
        answer = http.post("/v1/rewards", json={"model": MODEL, "trajectories": chunk.tolist()})
        answer.raise_for_status()
        out += answer.json()["rewards"]
        version = answer.json()["version"]
    return np.asarray(out, np.float64), version


def _mse(pred: NDArray[Any], true: NDArray[Any], mask: NDArray[np.bool_] | None = None) -> float:
    err = (pred - true) ** 2
    return float(err[mask].mean() if mask is not None else err.mean())


def _measure(
    http: httpx.Client, eval_x: NDArray[np.float32], eval_r: NDArray[Any], base: Any
) -> dict[str, Any]:
    pred, version = _served(http, eval_x)
    in_room = NEW_ROOM.contains_batch(eval_x)
    base_pred, _ = _served(http, base.observations)
    return {
        "version": version,
        "new_world_reward_mse": _mse(pred, eval_r),
        "new_world_return_mse": _mse(pred.sum(1), eval_r.sum(1)),
        "new_room_reward_mse": _mse(pred, eval_r, in_room),
        "base_test_reward_mse": _mse(base_pred, base.rewards),
        "base_test_return_mse": _mse(base_pred.sum(1), base.returns),
    }


def _submit(http: httpx.Client, x: NDArray[np.float32], y: NDArray[Any], source: str) -> int:
    def post(i: int) -> int:
        body = {
            "model": MODEL,
            "observations": x[i].tolist(),
            "return": float(y[i]),
            "episode_id": f"{source}-{i:05d}",
            "source": source,
        }
        for _ in range(5):
            try:
                answer = http.post("/v1/labels", json=body)
            except httpx.TransportError:
                time.sleep(0.2)
                continue
            if answer.status_code in (200, 201):
                return 1
            if answer.status_code < 500:
                raise RuntimeError(f"label {i}: {answer.status_code} {answer.text}")
            time.sleep(0.2)
        raise RuntimeError(f"label {i} was not acknowledged")

    with ThreadPoolExecutor(4) as pool:
        return sum(pool.map(post, range(len(x))))


def _via_sessions(http: httpx.Client, x: NDArray[np.float32], y: NDArray[Any]) -> int:
    for i in range(len(x)):
        sid = http.post("/v1/sessions", json={"model": MODEL, "record": True}).json()["session_id"]
        http.post(f"/v1/sessions/{sid}/steps", json={"t": 0, "observations": x[i].tolist()})
        body = {"return": float(y[i]), "source": "new-room"}
        http.post(f"/v1/sessions/{sid}/label", json=body).raise_for_status()
        http.delete(f"/v1/sessions/{sid}")
    return len(x)


def _retrain(args: list[str], log: Path) -> tuple[int, str]:
    command = ["spectator", "retrain", "--model", MODEL, *args, "--quiet"]
    print("$", " ".join(command), flush=True)
    cmd = [sys.executable, "-m", "spectator.cli", *command[1:]]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    with log.open("a") as f:
        f.write(" ".join(command) + "\n" + done.stdout + done.stderr)
    print(done.stdout, flush=True)
    if done.returncode not in (0, 3):
        raise RuntimeError(f"retrain failed ({done.returncode}):\n{done.stderr}")
    return done.returncode, " ".join(command)


def _parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("data/retrain-demo"))
    p.add_argument(
        "--checkpoint", type=Path, default=Path("runs/rl/served-models/key-csc/v1.safetensors")
    )
    p.add_argument("--base-dataset", type=Path, default=Path("data/key.npz"))
    p.add_argument("--labels", type=int, default=1000, help="new-room labels to submit")
    p.add_argument("--session-labels", type=int, default=100, help="of them, via sessions")
    p.add_argument("--eval", type=int, default=500, help="held-out agent trajectories")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--extra", default="", help="options added to every retrain (quick runs)")
    p.add_argument("--skip-refusal", action="store_true")
    return p.parse_args()


def main() -> None:
    args = _parse()
    out: Path = args.out
    if out.exists():
        shutil.rmtree(out)
    (out / "models" / MODEL).mkdir(parents=True)
    shipped = read_checkpoint(args.checkpoint).metadata
    shutil.copy(args.checkpoint, out / "models" / MODEL / f"v{shipped['version']}.safetensors")
    labels_url = f"sqlite:///{(out / 'labels.sqlite').resolve()}"
    rng = np.random.default_rng(args.seed)
    new_world = ExtendedKeyOracle()
    goals = (TREASURE, NEW_ROOM)
    eval_x = agent_rollouts(args.eval, rng, goals=goals, width=EXTENDED_WIDTH)
    eval_r = new_world.run_batch(eval_x).rewards
    label_x = agent_rollouts(args.labels, rng, goals=goals, width=EXTENDED_WIDTH)
    label_y = noisy_returns(new_world.run_batch(label_x).rewards.sum(1), rng)
    base_all = load_dataset(args.base_dataset)
    split_seed = int(shipped.get("training", {}).get("split_seed", 0) or 0)
    base_test = base_all.subset(split_indices(len(base_all), seed=split_seed)[2])
    assert np.allclose(KeyOracle().run_batch(base_test.observations).rewards, base_test.rewards)

    results: dict[str, Any] = {"shipped": str(args.checkpoint), "seed": args.seed}
    server = _Server(out / "models", labels_url, out / "server.log")
    try:
        with httpx.Client(base_url=server.url, timeout=60) as http:
            results["before"] = _measure(http, eval_x, eval_r, base_test)
            print("before:", results["before"], flush=True)
            running = http.post("/v1/sessions", json={"model": MODEL}).json()
            steps = {"t": 0, "observations": eval_x[0, :50].tolist()}
            http.post(f"/v1/sessions/{running['session_id']}/steps", json=steps)

            n_session = min(args.session_labels, args.labels)
            stored = _via_sessions(http, label_x[:n_session], label_y[:n_session])
            stored += _submit(http, label_x[n_session:], label_y[n_session:], "new-room")
            results["labels"] = {"new-room": stored, "via_sessions": n_session}
            results["stats_after_submission"] = http.get("/v1/labels/stats").json()

            common = ["--labels", labels_url, "--models", str(out / "models")]
            common += ["--base-dataset", str(args.base_dataset), *args.extra.split()]
            # Fine-tuning first, as a dry run: it cannot reach the new room
            # (docs/guide/retraining.md).
            code, command = _retrain(
                [*common, "--source", "new-room", "--dry-run", "--report", str(out / "fine.json")],
                out / "retrain.log",
            )
            results["fine_tune_dry_run"] = {"command": command, "exit": code}
            results["fine_tune_dry_run"] |= json.loads((out / "fine.json").read_text())
            scratch = ["--source", "new-room", "--from-scratch", "--reload", server.url]
            code, command = _retrain(
                [*common, *scratch, "--report", str(out / "accepted.json")], out / "retrain.log"
            )
            results["from_scratch"] = {"command": command, "exit": code}
            results["from_scratch"] |= json.loads((out / "accepted.json").read_text())
            results["after"] = _measure(http, eval_x, eval_r, base_test)
            print("after:", results["after"], flush=True)
            steps = {"t": 50, "observations": eval_x[0, 50:].tolist()}
            http.post(f"/v1/sessions/{running['session_id']}/steps", json=steps)
            results["sessions"] = {
                "running_session_version": http.get(f"/v1/sessions/{running['session_id']}").json()[
                    "version"
                ],
                "new_session_version": http.post("/v1/sessions", json={"model": MODEL}).json()[
                    "version"
                ],
            }

            if not args.skip_refusal:
                moved_x = agent_rollouts(
                    args.labels, rng, goals=(TREASURE, MOVED_TREASURE), width=1.0
                )
                moved_y = noisy_returns(MovedKeyOracle().run_batch(moved_x).rewards.sum(1), rng)
                results["labels"]["moved-treasure"] = _submit(
                    http, moved_x, moved_y, "moved-treasure"
                )
                moved = ["--source", "moved-treasure", "--reload", server.url]
                code, command = _retrain(
                    [*common, *moved, "--report", str(out / "refused.json")], out / "retrain.log"
                )
                results["moved_treasure"] = {"command": command, "exit": code}
                results["moved_treasure"] |= json.loads((out / "refused.json").read_text())
                results["after_refusal_version"] = _served(http, eval_x[:1])[1]
    finally:
        server.stop()
    (out / "results.json").write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    print(_markdown(results))


def _fmt(value: Any) -> str:
    return str(value) if isinstance(value, int) else f"{value:.4g}"


def _markdown(r: dict[str, Any]) -> str:
    b, a = r["before"], r["after"]
    rows = [
        ("served version", b["version"], a["version"]),
        (
            "new world: reward MSE (pooled over steps)",
            b["new_world_reward_mse"],
            a["new_world_reward_mse"],
        ),
        ("new world: return MSE", b["new_world_return_mse"], a["new_world_return_mse"]),
        (
            "new room: reward MSE (its steps only)",
            b["new_room_reward_mse"],
            a["new_room_reward_mse"],
        ),
        ("base test split: reward MSE", b["base_test_reward_mse"], a["base_test_reward_mse"]),
        ("base test split: return MSE", b["base_test_return_mse"], a["base_test_return_mse"]),
    ]
    header = (
        f"| served by the running server | before (v{b['version']}) | after (v{a['version']}) |"
    )
    lines = [header, "|---|---|---|"]
    for name, x, y in rows:
        lines.append(f"| {name} | {_fmt(x)} | {_fmt(y)} |")
    for key in ("fine_tune_dry_run", "from_scratch", "moved_treasure"):
        if key in r:
            g = r[key]["gate"]
            lines.append(
                f"\n{key}: `{r[key]['command']}` → exit {r[key]['exit']}; gate "
                f"{g['metric']} candidate {g['candidate']:.4g} vs current "
                f"v{g['current_version']} {g['current']:.4g}: "
                f"{'PASSED' if g['passed'] else 'REFUSED'}"
            )
    lines.append(f"\nsessions: {r['sessions']}; labels: {r['labels']}")
    if "after_refusal_version" in r:
        lines.append(f"served after the moved-treasure retrain: v{r['after_refusal_version']}")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
