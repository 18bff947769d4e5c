"""Simulator profiles: how kind the simulated world is to the vehicle.

A profile is a YAML file of simulator settings beside this module, applied under the
settings a user gives (every field stays overridable; unknown keys are refused as
everywhere else):

* ``ideal`` - the simulator of the first release, kept for regression and comparison:
  the true vehicle is its data sheet, thrust follows the command at once, the sensors'
  only errors are white noise, biases and independent dropouts.
* ``realistic`` - a vehicle drawn around its data sheet per run, thrusters with lag,
  dead band, weaker reverse and noise, and the sensors' real error terms, at the
  figures of named hardware (the README's realism table gives each number's source).
* ``harsh`` - the same terms at the bad end of what a field team meets.

``resolve(data)`` merges a profile under a settings mapping; ``SimulatorConfig``
applies it when it validates, so a log's recorded settings (every field explicit)
rebuild to the same configuration whatever the profile files say later.
"""

from __future__ import annotations

import copy
from functools import cache
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel

from minefish.core.errors import InvalidInputError
from minefish.core.yamlio import read_yaml

__all__ = [
    "COMMAND_PROFILE",
    "DEFAULT_PROFILE",
    "PROFILES",
    "ProfileName",
    "profile_settings",
    "resolve",
]

ProfileName = Literal["ideal", "realistic", "harsh"]
PROFILES: tuple[ProfileName, ...] = ("ideal", "realistic", "harsh")
DEFAULT_PROFILE: ProfileName = "ideal"
"""A ``SimulatorConfig`` built in code without a profile: the regression baseline the
tests and golden logs hold the stack to."""
COMMAND_PROFILE: ProfileName = "realistic"
"""What ``minefish run``, ``simulate``, ``campaign``, ``bench navigation``,
``experiment`` and ``scenario two-runs`` simulate when neither ``--profile`` nor the
mission's or simulator file's settings name a profile: the water a vehicle meets."""
_DIR = Path(__file__).parent


@cache
def _load(name: str) -> dict[str, Any]:
    path = _DIR / f"{name}.yaml"
    data, _, _ = read_yaml(path)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise InvalidInputError(
            "a profile must be a mapping of simulator settings", source=str(path)
        )
    return data


def profile_settings(name: str) -> dict[str, Any]:
    """The settings profile ``name`` applies (a fresh copy)."""
    if name not in PROFILES:
        raise InvalidInputError(
            "unknown simulator profile; choose one of " + ", ".join(PROFILES),
            field="profile",
            value=name,
        )
    return copy.deepcopy(_load(name))


def _plain(value: Any) -> Any:
    """Models given in code become the mappings of the fields they were given."""
    if isinstance(value, BaseModel):
        return {k: _plain(getattr(value, k)) for k in value.model_fields_set}
    return value


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        value = _plain(value)
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def resolve(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` with its profile's settings (``data["profile"]``, default ``ideal``)
    filled in under it. An unknown profile is left for validation to refuse."""
    name = data.get("profile", DEFAULT_PROFILE)
    if not isinstance(name, str) or name not in PROFILES:
        return data
    return _merge(copy.deepcopy(_load(name)), data)
