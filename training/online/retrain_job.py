"""The loop's background retrain: one gated retrain in a child process, and its report.

:class:`RetrainJob` starts ``python -m spectator.training.online.retrain_job SPEC REPORT``
and is polled by the loop (:meth:`RetrainJob.poll`); the child runs one retrain and writes
its report as JSON (atomically), so the agent keeps training while the reward model
trains, on another core, without sharing the GIL.

Which retrain: the loop has no base dataset (it starts from zero labels), so every task,
built-in or not, is retrained on its labels alone and gated on their test split (split by
``sha256(episode_id)``, which only grows as labels arrive):

- return labels: :func:`spectator.training.task_retrain.retrain_user_task`, the gate of
  ``spectator retrain`` for a user task (test return MSE not above the current version's);
- preferences or ratings: :func:`spectator.training.online.form_retrain.retrain_from_forms`
  (test order accuracy not below the current version's).

The report's ``status`` is ``published``, ``refused`` (the gate), ``waiting`` (too few
labels, or a split without any: the loop retries when more labels came) or ``failed``
(with the error).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from spectator.training.online.state import write_json_atomic

__all__ = ["RetrainJob", "run_job"]


@dataclass
class RetrainJob:
    """A retrain running in a child process; ``report`` is read once it exits."""

    spec_path: Path
    report_path: Path
    log_path: Path
    labels: int
    process: subprocess.Popen[bytes] | None = None
    started: float = 0.0

    def start(self, spec: dict[str, Any]) -> None:
        write_json_atomic(self.spec_path, spec)
        self.report_path.unlink(missing_ok=True)
        with self.log_path.open("ab") as log:
            self.process = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "spectator.training.online.retrain_job",
                    str(self.spec_path),
                    str(self.report_path),
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        self.started = time.monotonic()

    def poll(self) -> dict[str, Any] | None:
        """The report once the child has exited (``None`` while it runs)."""
        assert self.process is not None
        code = self.process.poll()
        if code is None:
            return None
        if self.report_path.exists():
            report: dict[str, Any] = json.loads(self.report_path.read_text())
        else:
            tail = self.log_path.read_text(errors="replace")[-1500:]
            report = {"status": "failed", "message": f"retrain exited with {code}: {tail}"}
        report["seconds"] = round(time.monotonic() - self.started, 1)
        return report

    def wait(self, timeout: float | None = None) -> dict[str, Any]:
        assert self.process is not None
        self.process.wait(timeout)
        report = self.poll()
        assert report is not None
        return report

    def stop(self) -> None:
        """Ends the child (by its own PID) if it still runs."""
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)


def run_job(spec: dict[str, Any]) -> dict[str, Any]:
    """Runs the retrain ``spec`` describes (module docstring) and returns its report."""
    from spectator.training.label_runs import LabelTrainingError
    from spectator.training.online.form_retrain import retrain_from_forms
    from spectator.training.retrain_parts import RetrainError, RetrainSpec
    from spectator.training.task_retrain import retrain_user_task

    retrain = RetrainSpec(
        model=spec["model"],
        labels=spec["labels"],
        models_dir=Path(spec["models_dir"]),
        from_scratch=bool(spec.get("from_scratch", True)),
        train_overrides=dict(spec.get("train_overrides", {})),
        sources=tuple(spec.get("sources", ())),
        tolerance=float(spec.get("tolerance", 0.0)),
    )
    lines: list[str] = []

    def echo(line: str) -> None:
        lines.append(line)
        print(line, flush=True)

    try:
        if spec["kind"] == "return":
            from spectator.training.label_runs import load_label_data
            from spectator.training.retrain_parts import task_and_arch

            task, _ = task_and_arch(retrain.model)
            load_label_data(retrain.labels, task, sources=retrain.sources, kinds=("return",))
            done = retrain_user_task(retrain, echo=echo)
            report: dict[str, Any] = {
                "published": done.published,
                "version": done.version,
                "path": None if done.path is None else str(done.path),
                "gate": done.gate.as_dict(),
                "metrics": done.metrics,
                "data": done.data,
            }
        else:
            report = retrain_from_forms(retrain, echo=echo)
    except LabelTrainingError as exc:
        return {"status": "waiting", "message": str(exc), "log": lines}
    except (RetrainError, ValueError) as exc:
        return {"status": "failed", "message": str(exc), "log": lines}
    report["status"] = "published" if report["published"] else "refused"
    report["log"] = lines
    return report


def main(argv: list[str]) -> int:
    spec_path, report_path = Path(argv[0]), Path(argv[1])
    spec = json.loads(spec_path.read_text())
    report = run_job(spec)
    write_json_atomic(report_path, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
