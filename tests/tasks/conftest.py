"""Shared fixtures for the task tests."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def _check_env_strict(env: Any) -> None:
    """``check_env`` with every warning an error, except the one about checking a wrapper."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    problems = [
        str(w.message) for w in caught if "different from the unwrapped" not in str(w.message)
    ]
    assert not problems, problems


@pytest.fixture
def strict_check_env() -> Callable[[Any], None]:
    return _check_env_strict
