"""``GET /v1/models`` and ``GET /v1/models/{name}`` (``name@version`` for one version)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from starlette.responses import Response

from spectator.service.api.deps import RegistryDep, SettingsDep
from spectator.service.api.responses import json_response
from spectator.service.api.schemas import ModelDetail, ModelList, Problem
from spectator.service.problem import ProblemError
from spectator.service.served_model import ServedModel, parse_model_ref

__all__ = ["router"]

router = APIRouter(prefix="/v1/models", tags=["models"])


def _summary(name: str, versions: dict[int, ServedModel]) -> dict[str, Any]:
    latest = versions[max(versions)]
    info = latest.info()
    return {
        "name": name,
        "task": info["task"],
        "arch": info["arch"],
        "latest": latest.version,
        "versions": sorted(versions),
        "obs_dim": info["obs_dim"],
        "obs_names": info["obs_names"],
        "hidden_size": info["hidden_size"],
        "members": info["members"],
        "metrics": info["metrics"],
    }


@router.get("", response_model=ModelList, summary="Every served model and its versions")
async def list_models(registry: RegistryDep, settings: SettingsDep) -> Response:
    models = [_summary(name, registry.versions(name)) for name in registry.names()]
    return json_response({"models": models, "directory": str(settings.models_dir)})


@router.get(
    "/{ref}",
    response_model=ModelDetail,
    summary="One model: every version's details (or one, with name@version)",
    responses={404: {"model": Problem}, 410: {"model": Problem}, 422: {"model": Problem}},
)
async def get_model(ref: str, registry: RegistryDep) -> Response:
    name, version = parse_model_ref(ref)
    versions = registry.versions(name)
    unserved = not versions if version is None else version not in versions
    if unserved and (refused := registry.refusal(name, version)) is not None:
        raise ProblemError(
            "model-version-retired",
            f"{refused.ref} is not served: {refused.reason(for_client=True)}",
            model=name,
            version=refused.version,
            content_hash=refused.recorded,
            refused_hash=refused.found,
        )
    if not versions:
        served = ", ".join(registry.names()) or "none yet"
        raise ProblemError(
            "model-not-found", f"no model named {name!r}; this server serves: {served}"
        )
    if version is not None:
        if version not in versions:
            raise ProblemError(
                "model-version-not-found",
                f"{name} has no version {version}; it has "
                f"{', '.join(str(v) for v in sorted(versions))}",
                versions=sorted(versions),
            )
        versions = {version: versions[version]}
    return json_response(
        {
            "name": name,
            "latest": max(registry.versions(name)),
            "versions": [versions[v].info() for v in sorted(versions)],
        }
    )
