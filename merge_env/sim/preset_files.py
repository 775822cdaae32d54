"""Driver presets as JSON files: what ``mergebench calibrate`` writes and ``--preset-file`` reads.

A preset file is ``{"format": "mergebench-preset", "version": 1, "preset": {...}}`` where
``preset`` holds every field of :class:`merge_env.sim.drivers.DriverPreset`, nested dataclasses
(road, IDM distribution, host and target models) as mappings and tuples as lists, plus optional
provenance (``"calibration"``: targets, trials, before / after figures). Reading rebuilds the
frozen dataclasses, so every field is validated as in code.
"""

from __future__ import annotations

import dataclasses
import json
import os
import typing
from pathlib import Path
from typing import TYPE_CHECKING, Any

from merge_env.io import atomic_write_text

if TYPE_CHECKING:
    from merge_env.sim.drivers import DriverPreset

__all__ = ["FORMAT", "load_preset", "preset_from_dict", "preset_to_dict", "save_preset"]

FORMAT = "mergebench-preset"
"""Value of the ``format`` key of a preset file."""
_VERSION = 1


def preset_to_dict(preset: DriverPreset) -> dict[str, Any]:
    """Every field of ``preset`` as JSON-ready values (nested mappings, lists)."""
    return json.loads(json.dumps(dataclasses.asdict(preset)))


def _build(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping for {cls.__name__}, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown field of {cls.__name__}")
    kw = {}
    for name, val in data.items():
        typ = hints[name]
        if dataclasses.is_dataclass(typ):
            kw[name] = _build(typ, val, f"{where}.{name}")
        elif isinstance(val, list):
            kw[name] = tuple(val)
        else:
            kw[name] = val
    try:
        return cls(**kw)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def preset_from_dict(data: dict[str, Any], where: str = "preset") -> DriverPreset:
    """Rebuild a :class:`DriverPreset` from :func:`preset_to_dict`'s mapping.

    Raises:
        ValueError: naming the field on unknown fields or invalid values.
    """
    # imported here, not at module top: merge_env.sim.drivers reads its shipped calibrated presets
    # with this module while it is being imported (the module-level import would be a cycle)
    from merge_env.sim.drivers import DriverPreset

    return _build(DriverPreset, data, where)


def save_preset(preset: DriverPreset, path: str | os.PathLike[str], **provenance: Any) -> Path:
    """Write ``preset`` (and provenance, e.g. ``calibration={...}``) to a JSON file atomically."""
    doc = {"format": FORMAT, "version": _VERSION, "preset": preset_to_dict(preset), **provenance}
    return atomic_write_text(path, json.dumps(doc, indent=1) + "\n")


def load_preset(path: str | os.PathLike[str]) -> DriverPreset:
    """Read a preset file written by :func:`save_preset` (or ``mergebench calibrate``).

    Raises:
        FileNotFoundError: if there is no such file.
        ValueError: one line naming the file and the problem.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such preset file")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: line {exc.lineno}: not valid JSON ({exc.msg})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or "preset" not in doc:
        raise ValueError(f"{p}: not a mergebench preset file (needs format {FORMAT!r} and 'preset')")
    return preset_from_dict(doc["preset"], where=f"{p}: preset")
