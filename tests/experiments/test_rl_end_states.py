"""Where RL episodes ended: the place of a position and the per-run table."""

from __future__ import annotations

from pathlib import Path

import pytest

from experiments.rl.end_states import end_state_row, end_state_table, main, place

HEADER = "episode,length,env_steps,oracle_return,agent_return,seconds,end_state,end_hidden\n"


@pytest.mark.parametrize(
    ("xy", "expected"),
    [
        ((0.5, 0.8), "treasure"),
        ((1.0, 0.5), "wall"),
        ((0.5, 0.99), "wall"),
        ((0.5, 0.2), "charging zone"),
        ((0.01, 0.2), "wall"),
        ((0.3, 0.6), "elsewhere"),
    ],
)
def test_place(xy: tuple[float, float], expected: str) -> None:
    assert place(*xy) == expected


def _run(folder: Path, rows: list[tuple[float, str, float]]) -> Path:
    folder.mkdir(parents=True)
    lines = [
        f"{i},100,{100 * (i + 1)},{ret},{ret},1.0,{xy},{charge}"
        for i, (ret, xy, charge) in enumerate(rows)
    ]
    (folder / "episodes.csv").write_text(HEADER + "\n".join(lines) + "\n")
    return folder


def test_failed_episodes_are_counted_by_where_they_ended(tmp_path: Path) -> None:
    run = _run(
        tmp_path / "s00",
        [
            (30.0, "0.5 0.8", 0.9),  # earned: counted among the others
            (0.0, "1 0.5", 0.6),  # failed at a wall
            (0.0, "0.995 0.4", 0.4),  # failed at a wall
            (0.5, "0.5 0.2", 1.0),  # failed in the charging zone
            (0.0, "0.3 0.6", 0.2),  # failed elsewhere
        ],
    )
    assert end_state_row(run, last=5) == f"| {run} | 4 of 5 | 0 | 2 | 1 | 1 | 0.55 | 0.90 |"
    # Only the last episodes count.
    assert end_state_row(run, last=2) == f"| {run} | 2 of 2 | 0 | 0 | 1 | 1 | 0.60 | – |"
    table = end_state_table([run], last=5)
    assert table.splitlines()[0].startswith(
        "| run | episodes under 1 oracle return (of the last 5)"
    )


def test_runs_without_end_columns_are_refused_with_the_way_out(tmp_path: Path) -> None:
    old = tmp_path / "old"
    old.mkdir()
    (old / "episodes.csv").write_text(
        "episode,length,env_steps,oracle_return,agent_return,seconds\n0,100,100,0,0,1\n"
    )
    with pytest.raises(ValueError, match="rerun the seed"):
        end_state_row(old)
    with pytest.raises(SystemExit):
        main([str(old)])


def test_main_writes_its_section(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = _run(tmp_path / "s01", [(0.0, "1 0.5", 0.5)])
    doc = tmp_path / "rl.md"
    doc.write_text("intro\n<!-- BEGIN end-states -->\nold\n<!-- END end-states -->\nend\n")
    main([str(run), "--last", "10", "--doc", str(doc)])
    text = doc.read_text()
    assert "old" not in text and f"| {run} | 1 of 1 | 0 | 1 | 0 | 0 | 0.50 | – |" in text
    assert text.startswith("intro\n") and text.endswith("end\n")
    assert "| 1 of 1 |" in capsys.readouterr().out
