"""What ``import spectator.client`` loads: never torch, SB3 or our server-side packages;
``spectator.client.sb3`` is the one module that brings Stable-Baselines3 in."""

from __future__ import annotations

import subprocess
import sys

import pytest


def _loaded_after(statement: str) -> set[str]:
    code = f"import sys; {statement}; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    # Our packages by their second name (spectator.client -> client), others by their first.
    return {
        name.split(".")[1] if name.startswith("spectator.") else name.split(".")[0]
        for name in out.split()
    }


def test_import_client_loads_no_torch_sb3_or_server_code() -> None:
    loaded = _loaded_after(
        "from spectator import client; client.RemoteReward; client.AsyncRewardClient"
    )
    assert {"client", "httpx", "gymnasium", "numpy"} <= loaded
    assert (
        not {"torch", "stable_baselines3", "models", "service", "training", "tasks", "cli"} & loaded
    )


@pytest.mark.slow
def test_the_sb3_adapter_is_where_sb3_comes_in() -> None:
    assert "stable_baselines3" in _loaded_after("import spectator.client.sb3")
