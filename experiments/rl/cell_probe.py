"""What an agent sees of a model's memory: h and c along a scripted path, beside the oracle.

Run: ``python -m experiments.rl.cell_probe --task charger --at 0.5 0.1 --steps 100
--checkpoint models/checkpoints/charger-csc/v2.safetensors [--checkpoint ...]
[--doc docs/paper/rl.md]``. The path stays at one position for ``--steps`` steps (for Charger,
inside the charging zone, where the charge the treasure will pay grows by 0.02 a step). For
each checkpoint it tabulates, every ``--every`` steps, the oracle's hidden state and the
model's h and c after the step. An agent given ``observe="h"`` sees only h: where h stops
moving while the oracle's state still changes, h does not tell the agent what it needs, and
c (``observe="hc"``) does. ``--doc`` writes the tables into the page's ``cell-probe`` section.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from experiments.doc_sections import write_section
from spectator.models import load_checkpoint
from spectator.tasks.registry import make_oracle

__all__ = ["probe_table"]


def _vector(values: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:+.3f}" for v in values) + "]"


def probe_table(task: str, checkpoint: Path, at: Sequence[float], steps: int, every: int) -> str:
    """A markdown table: step, oracle hidden state, the model's h and c, its reward."""
    ckpt = load_checkpoint(checkpoint)
    model = ckpt.model.eval()
    oracle = make_oracle(task)
    state = np.asarray(at, dtype=np.float32)[None, :]  # 1,D
    hidden = oracle.initial_hidden()
    lines = [
        f"{ckpt.name} v{ckpt.version} (`{checkpoint}`), staying at {list(at)}:",
        "",
        f"| t | oracle {', '.join(oracle.hidden_names)} | h | c | model reward |",
        "|---|---|---|---|---|",
    ]
    stream = None
    for t in range(1, steps + 1):
        hidden, _ = oracle.step(hidden, state[0])
        reward, h, stream = model.predict_step(state, stream)
        if t % every == 0 or t == 1:
            lines.append(
                f"| {t} | {_vector(np.asarray(hidden))} | {_vector(h[0])} | "
                f"{_vector(stream.c[0].numpy())} | {float(reward[0]):+.3f} |"
            )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.rl.cell_probe", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--task", required=True)
    parser.add_argument("--checkpoint", type=Path, action="append", required=True)
    parser.add_argument("--at", type=float, nargs="+", required=True, help="the position")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--every", type=int, default=10)
    parser.add_argument("--doc", type=Path, help="write the tables into its cell-probe section")
    args = parser.parse_args(argv)
    tables = [probe_table(args.task, c, args.at, args.steps, args.every) for c in args.checkpoint]
    command = (
        f"python -m experiments.rl.cell_probe --task {args.task} --at "
        f"{' '.join(str(a) for a in args.at)} --steps {args.steps} --every {args.every} "
        + " ".join(f"--checkpoint {c}" for c in args.checkpoint)
    )
    text = "\n\n".join(tables) + f"\n\nFrom `{command}`."
    print(text)
    if args.doc is not None:
        write_section(args.doc, "cell-probe", text)


if __name__ == "__main__":
    main()
