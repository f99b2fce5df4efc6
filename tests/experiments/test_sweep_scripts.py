"""experiments/scripts/train_all.sh and label_noise.sh: two sweeps started side by side
train each run once, finished runs are skipped, and a run in progress keeps its log;
editing a script while it runs does not change the running sweep.

The scripts run on a copy in a temporary directory with a fake ``spectator`` on PATH that
records each call, sleeps a little and writes the run's metrics.json (and a ``python`` that
sends ``python -m experiments.rl ...`` to it as ``spectator rl ...``).
"""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = ROOT / "experiments" / "scripts"

FAKE_PYTHON = r"""#!/usr/bin/env bash
if [ "${1:-}" = -m ] && [ "${2:-}" = experiments.rl ]; then shift 2; exec spectator rl "$@"; fi
exec REAL_PYTHON "$@"
"""

FAKE_SPECTATOR = r"""#!/usr/bin/env bash
echo "$*" >> "$CALLS"
if [ -n "${CLOBBER:-}" ] && [ "$1" != data ]; then
    # Rewrite the running sweep script in place (same file, as an editor saving it does),
    # longer than it was: a bash that reads its script as it goes would run the new tail.
    { head -c 20000 /dev/zero | tr '\0' '\n'; echo 'echo CLOBBERED; exit 7'; } > "$CLOBBER"
fi
if [ "$1" = data ]; then mkdir -p data && touch "data/$3.npz" && exit 0; fi
if [ "$1" = pending ]; then  # a run is finished when its metrics.json exists
    while read -r task model repeat; do
        run="runs/$task/$model/r$(printf %02d "$repeat")"
        [ -f "$run/metrics.json" ] || echo "$task $model $repeat"
    done
    exit 0
fi
command=$1 task= model= repeat=0 noise= reward= seed=0 out=
while [ $# -gt 0 ]; do
    case "$1" in
        --task) task=$2; shift ;;
        --model) model=$2; shift ;;
        --first-repeat) repeat=$2; shift ;;
        --label-noise) noise=$2; shift ;;
        --reward) reward=$2; shift ;;
        --first-seed) seed=$2; shift ;;
        --out) out=$2; shift ;;
    esac
    shift
done
if [ "$command" = rl ]; then
    dir="$out/$task/$reward/s$(printf %02d "$seed")" file=summary.json
else
    dir="runs/$task/$model${noise:+/noise$noise}/r$(printf %02d "$repeat")" file=metrics.json
fi
echo "training $dir"
sleep 0.3
mkdir -p "$dir" && echo '{}' > "$dir/$file"
echo "trained $dir"
"""


@pytest.fixture
def sandbox(tmp_path: Path) -> tuple[Path, dict[str, str]]:
    (tmp_path / "experiments" / "scripts").mkdir(parents=True)
    for name in ("train_all.sh", "label_noise.sh", "rl_all.sh", "ensembles.sh"):
        shutil.copy(SCRIPTS / name, tmp_path / "experiments" / "scripts" / name)
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name, text in (("spectator", FAKE_SPECTATOR), ("python", FAKE_PYTHON)):
        fake = bin_dir / name
        fake.write_text(text.replace("REAL_PYTHON", sys.executable))
        fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    env = {
        **os.environ,
        "PATH": f"{bin_dir}:{os.environ['PATH']}",
        "CALLS": str(tmp_path / "calls"),
    }
    return tmp_path, env


def _trainings(root: Path) -> Counter[str]:
    calls = (root / "calls").read_text().splitlines() if (root / "calls").exists() else []
    return Counter(c for c in calls if c.startswith(("train ", "rl ")))


def _run_side_by_side(root: Path, env: dict[str, str], *args: str) -> None:
    procs = [
        subprocess.Popen(["bash", str(root / "experiments/scripts" / args[0]), *args[1:]], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for _ in range(2)
    ]  # fmt: skip
    for proc in procs:
        out, _ = proc.communicate(timeout=120)
        assert proc.returncode == 0, out
        assert "FAILED" not in out, out


def test_two_label_noise_sweeps_train_each_run_once(sandbox: tuple[Path, dict[str, str]]) -> None:
    root, env = sandbox
    done = root / "runs" / "timer" / "csc" / "noise0.1" / "r00"
    done.mkdir(parents=True)
    (done / "metrics.json").write_text("{}")
    _run_side_by_side(root, env, "label_noise.sh", "1", "timer")
    trainings = _trainings(root)
    assert sum(trainings.values()) == 11  # 4 noise levels × 3 repeats, one already finished
    assert set(trainings.values()) == {1}
    assert not any("--label-noise 0.1 --first-repeat 0" in c for c in trainings)
    for log in (root / "runs" / "logs").glob("timer-csc-noise*.log"):
        text = log.read_text()
        assert text.startswith("training ") and "trained " in text, log  # never truncated


def test_the_ensembles_script_trains_each_task_as_documented_and_ships_the_best(
    sandbox: tuple[Path, dict[str, str]],
) -> None:
    """A 2D task's candidates in one batched call, Lunar Lander's one job each; all on split
    0; then one `spectator models ensemble` a task (Lunar Lander: the best three)."""
    root, env = sandbox
    done = subprocess.run(
        ["bash", str(root / "experiments/scripts/ensembles.sh"), "key", "lunar_lander"],
        env=env, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    calls = (root / "calls").read_text().splitlines()
    assert sorted(c for c in calls if c.startswith("data ")) == [
        "data generate key --out data/key.npz",
        "data generate lunar_lander --out data/lunar_lander.npz",
    ]
    trains = sorted(c for c in calls if c.startswith("train "))
    tail = "--split-seed 0 --out runs/ensembles --quiet"
    assert trains == sorted(
        [f"train --task key --model csc --first-repeat 0 --repeats 5 {tail}"]
        + [f"train --task lunar_lander --model csc --first-repeat {k} --repeats 1 {tail}"
           for k in range(5)]
    )  # fmt: skip
    assert [c for c in calls if c.startswith("models ")] == [
        "models ensemble --runs runs/ensembles/key/csc --best 5 --out models/checkpoints",
        "models ensemble --runs runs/ensembles/lunar_lander/csc --best 3 --out models/checkpoints",
    ]
    assert (root / "runs" / "logs" / "ensembles-lunar_lander-r4.log").exists()


def test_two_training_sweeps_train_each_run_once(sandbox: tuple[Path, dict[str, str]]) -> None:
    root, env = sandbox
    _run_side_by_side(root, env, "train_all.sh", "1", "dial")
    trainings = _trainings(root)
    assert sum(trainings.values()) == 10 + 3 * 5  # CSC 10 repeats, each baseline 5
    assert set(trainings.values()) == {1}
    for log in (root / "runs" / "logs").glob("dial-*.log"):
        text = log.read_text()
        assert text.startswith("training ") and "trained " in text, log


@pytest.mark.parametrize(
    ("script", "args", "runs"),
    [
        ("train_all.sh", ["1", "dial"], 25),
        ("label_noise.sh", ["1", "key"], 12),
        ("rl_all.sh", ["1"], 4),
    ],
)
def test_a_script_edited_while_it_runs_finishes_as_it_started(
    sandbox: tuple[Path, dict[str, str]], script: str, args: list[str], runs: int
) -> None:
    root, env = sandbox
    path = root / "experiments" / "scripts" / script
    rl = {"TASKS": "key", "REWARDS": "oracle oracle-no-hidden", "SEEDS": "2"}  # no server
    proc = subprocess.run(["bash", str(path), *args], env={**env, **rl, "CLOBBER": str(path)},
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert "CLOBBERED" in path.read_text()  # the fake did rewrite it
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "CLOBBERED" not in proc.stdout
    assert sum(_trainings(root).values()) == runs
