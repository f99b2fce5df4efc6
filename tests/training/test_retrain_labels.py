"""Training reads what the service writes: labels submitted through the API come back out of
`spectator labels export` as a dataset that ``load_dataset`` reads (SQLite and the real
PostgreSQL). Both sides use one declaration of the database: spectator.labelstore."""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from spectator.cli import app as cli
from spectator.models import ModelConfig, build_model, save_checkpoint
from spectator.service import Settings, create_app
from spectator.training import label_export
from spectator.training.datasets import load_dataset

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=".*install `httpx2`", category=UserWarning)
    from fastapi.testclient import TestClient


@pytest.fixture(scope="module")
def models_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("label-models")
    torch.manual_seed(0)
    config = ModelConfig.from_preset("csc", "nav2d", obs_names=("x", "y"))
    save_checkpoint(build_model(config).eval(), root / "key-csc" / "v1.safetensors", task="key")
    return root


def test_labels_submitted_over_http_export_to_a_loadable_dataset(
    label_url: str, models_dir: Path, tmp_path: Path, rng: np.random.Generator
) -> None:
    trajectories = [rng.uniform(size=(int(n), 2)).astype(np.float32) for n in (3, 7, 5, 1)]
    returns = [0.5, -1.25, 3.0, 1e-3]
    sources = ["oracle", "oracle", "rater", "oracle"]
    settings = Settings(models_dir=models_dir, poll_interval_s=0, label_store=label_url)
    with TestClient(create_app(settings)) as client:
        deadline = time.monotonic() + 10
        while client.get("/readyz").status_code != 200 and time.monotonic() < deadline:
            time.sleep(0.01)
        for i, (x, ret, source) in enumerate(zip(trajectories, returns, sources, strict=True)):
            body = {"model": "key-csc", "observations": x.tolist(), "return": ret}
            body |= {"episode_id": f"ep-{i}", "source": source}
            assert client.post("/v1/labels", json=body).status_code == 201
        other = {"model": "key-csc", "observations": [[0.5, 0.5]], "return": 9.0}
        assert client.post("/v1/labels", json=other | {"source": "spam"}).status_code == 201

    runner = CliRunner()
    stats = runner.invoke(cli, ["labels", "stats", "--labels", label_url])
    assert stats.exit_code == 0, stats.output
    assert "oracle" in stats.output and "total 5 labels" in stats.output

    out = tmp_path / "exported" / "key-labels.npz"
    command = ["labels", "export", "--model", "key-csc", "--out", str(out), "--labels"]
    done = runner.invoke(cli, [*command, label_url, "--source", "oracle", "--source", "rater"])
    assert done.exit_code == 0, done.output
    assert "exported 4 labels of key-csc" in done.output
    ds = load_dataset(out)
    assert ds.task == "key" and len(ds) == 4 and ds.obs_names == ("x", "y")
    np.testing.assert_array_equal(ds.lengths, [3, 7, 5, 1])
    np.testing.assert_array_equal(ds.returns, returns)
    np.testing.assert_array_equal(ds.outcomes, [-1] * 4)
    for i, x in enumerate(trajectories):
        np.testing.assert_array_equal(ds.observations[i, : len(x)], x)
        assert not ds.observations[i, len(x) :].any()
        assert ds.rewards[i, len(x) - 1] == np.float32(returns[i])  # credited to the last step
    assert ds.metadata["rewards_known"] is False
    assert ds.metadata["sources"] == {"oracle": 3, "rater": 1}

    labels = label_export.read_labels(label_url, "key-csc")
    assert labels.episode_ids[:4] == ["ep-0", "ep-1", "ep-2", "ep-3"]
    assert labels.sources == [*sources, "spam"]


def test_reading_a_missing_store_says_where_it_looked(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'none.sqlite'}"
    with pytest.raises(label_export.LabelReadError, match="no label store"):
        label_export.read_labels(url, "key-csc")
    result = CliRunner().invoke(cli, ["labels", "stats", "--labels", url])
    assert result.exit_code == 2 and "no label store" in result.output
    assert not (tmp_path / "none.sqlite").exists()
