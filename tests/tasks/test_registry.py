"""The task registry: the names other packages rely on and what each task needs."""

from __future__ import annotations

import pytest

from spectator.tasks import TASK_NAMES, UnknownTaskError, get_task, make_env, make_oracle
from spectator.tasks.lunar_lander import LUNAR_OBS_NAMES


def test_the_task_names_are_the_contract() -> None:
    assert TASK_NAMES == (
        "toggle_switch", "push_switch", "dial", "timer", "moving", "key", "charger", "lunar_lander",
    )  # fmt: skip


@pytest.mark.parametrize(
    ("task", "preset", "normaliser", "label_scale", "max_steps", "bags"),
    [
        ("toggle_switch", "toy", "zscore", 1.0, 20, 5000),
        ("push_switch", "toy", "zscore", 1.0, 20, 5000),
        ("dial", "toy", "zscore", 1.0, 20, 5000),
        ("timer", "nav2d", "zscore", 1.0, 100, 5000),
        ("key", "nav2d", "zscore", 1.0, 100, 5000),
        ("lunar_lander", "lunar", "minmax", 100.0, 500, 9762),
    ],
)
def test_task_specs(
    task: str, preset: str, normaliser: str, label_scale: float, max_steps: int, bags: int
) -> None:
    spec = get_task(task)
    assert (spec.preset, spec.normaliser, spec.label_scale) == (preset, normaliser, label_scale)
    assert (spec.max_steps, spec.default_bags) == (max_steps, bags)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_spec_and_oracle_agree_on_the_observation(task: str) -> None:
    spec, oracle = get_task(task), make_oracle(task)
    assert spec.obs_names == oracle.obs_names and spec.obs_dim == oracle.obs_dim
    assert oracle.name == task


def test_observation_names() -> None:
    assert get_task("key").obs_names == ("x", "y")
    assert get_task("lunar_lander").obs_names == LUNAR_OBS_NAMES
    assert len(LUNAR_OBS_NAMES) == 8
    assert get_task("push_switch").obs_names == ("push", "value")
    assert get_task("dial").obs_names == ("move", "value")


def test_unknown_task_lists_the_known_ones() -> None:
    with pytest.raises(UnknownTaskError, match="unknown task 'foo': choose one of toggle_switch, "):
        get_task("foo")
    with pytest.raises(UnknownTaskError):
        make_oracle("foo")


def test_toy_tasks_have_no_environment_and_oracle_options_pass_through() -> None:
    with pytest.raises(ValueError, match="no environment"):
        make_env("dial")
    assert make_oracle("push_switch", pays_when="off").pays_when == "off"  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="append_hidden needs oracle_reward"):
        make_env("key", oracle_reward=False, append_hidden=True)
