"""Driver presets as JSON files: what ``mergebench calibrate`` writes and ``--preset-file`` reads.

A preset file is ``{"format": "mergebench-preset", "version": 1, "preset": {...}}`` where
``preset`` holds every field of :class:`merge_env.sim.drivers.DriverPreset`, nested dataclasses
(road, IDM distribution, host and target models) as mappings and tuples as lists, plus optional
provenance (``"calibration"``: targets, trials, before / after figures). Reading rebuilds the
frozen dataclasses, so every field is validated as in code; before that each value is checked
against its field's type: a number is a JSON number (not ``null``, ``true`` or a string), finite
and at most :data:`MAX_ABS` in size, a tuple a list of exactly its length, a string at most
:data:`MAX_STR` characters. ``version`` must be a known one (:data:`VERSIONS`), the file at most
:data:`MAX_FILE_BYTES`. Every error is one line naming the file and the field
(``p.json: preset.idm.v0[2]: must be a finite number, got null``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import typing
from pathlib import Path
from typing import TYPE_CHECKING, Any

from merge_env.io import atomic_write_text

if TYPE_CHECKING:
    from merge_env.sim.drivers import DriverPreset

__all__ = [
    "FORMAT",
    "MAX_ABS",
    "MAX_FILE_BYTES",
    "MAX_STR",
    "VERSIONS",
    "load_preset",
    "preset_from_dict",
    "preset_to_dict",
    "save_preset",
]

FORMAT = "mergebench-preset"
"""Value of the ``format`` key of a preset file."""
_VERSION = 1
VERSIONS = (1,)
"""Preset-file versions this package reads."""
MAX_ABS = 1e6
"""Largest magnitude of a number in a preset (every field is a speed, time, distance, factor or
lane number far below it)."""
MAX_STR = 100
"""Longest string in a preset (the preset's and its road's names) [characters]."""
MAX_TUPLE = 32
"""Most items of a variable-length tuple (``road.main_lanes``)."""
MAX_FILE_BYTES = 1 << 20
"""Largest preset file read [bytes] (a written one is about 4 KB, with provenance)."""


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
    kw = {name: _value(hints[name], val, f"{where}.{name}") for name, val in data.items()}
    try:
        return cls(**kw)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def _number(val: Any, where: str, integer: bool = False) -> Any:
    """``val`` if it is a JSON number (an integer where ``integer``), finite, ``|val| <=
    MAX_ABS``."""
    kind = "an integer" if integer else "a finite number"
    ok_type = isinstance(val, int) if integer else isinstance(val, (int, float))
    if not ok_type or isinstance(val, bool):
        raise ValueError(f"{where}: must be {kind}, got {_shown(val)}")
    if isinstance(val, int) and abs(val) > MAX_ABS:  # before float(): 10**400 overflows
        shown = f"a {len(str(abs(val)))}-digit integer" if abs(val) > 10**30 else str(val)
        raise ValueError(f"{where}: must be at most {MAX_ABS:g} in magnitude, got {shown}")
    if not math.isfinite(val):
        raise ValueError(f"{where}: must be {kind}, got {val!r}")
    if abs(val) > MAX_ABS:
        raise ValueError(f"{where}: must be at most {MAX_ABS:g} in magnitude, got {val!r}")
    return int(val) if integer else float(val)


def _shown(val: Any) -> str:
    if val is None:
        return "null"
    if isinstance(val, bool):
        return "true" if val else "false"
    if isinstance(val, (dict, list)):
        return "a mapping" if isinstance(val, dict) else "a list"
    text = json.dumps(val) if isinstance(val, str) else repr(val)
    return text if len(text) <= 40 else text[:37] + "..."


def _value(typ: Any, val: Any, where: str) -> Any:
    """``val`` checked against (and converted to) the field type ``typ``."""
    if dataclasses.is_dataclass(typ):
        return _build(typ, val, where)  # type: ignore[arg-type]
    if typ is float:
        return _number(val, where)
    if typ is int:
        return _number(val, where, integer=True)
    if typ is bool:
        if not isinstance(val, bool):
            raise ValueError(f"{where}: must be true or false, got {_shown(val)}")
        return val
    if typ is str:
        if not isinstance(val, str) or not val:
            raise ValueError(f"{where}: must be a non-empty string, got {_shown(val)}")
        if len(val) > MAX_STR:
            raise ValueError(f"{where}: must be at most {MAX_STR} characters, got {len(val)}")
        return val
    if typing.get_origin(typ) is tuple:
        args = typing.get_args(typ)
        if not isinstance(val, list):
            raise ValueError(f"{where}: must be a list, got {_shown(val)}")
        if len(args) == 2 and args[1] is Ellipsis:
            if not 1 <= len(val) <= MAX_TUPLE:
                raise ValueError(f"{where}: must hold 1 to {MAX_TUPLE} items, got {len(val)}")
            args = (args[0],) * len(val)
        elif len(val) != len(args):
            raise ValueError(f"{where}: must hold {len(args)} items, got {len(val)}")
        return tuple(_value(t, v, f"{where}[{i}]") for i, (t, v) in enumerate(zip(args, val)))
    raise ValueError(f"{where}: field type {typ!r} cannot be read from a file")  # pragma: no cover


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
    if p.stat().st_size > MAX_FILE_BYTES:
        raise ValueError(f"{p}: {p.stat().st_size} bytes, larger than a preset file can be "
                         f"({MAX_FILE_BYTES} bytes)")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: line {exc.lineno}: not valid JSON ({exc.msg})") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not UTF-8 text (byte {exc.start})") from None
    except RecursionError:
        raise ValueError(f"{p}: JSON nested too deeply for a preset file") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise ValueError(f"{p}: not a valid preset file ({str(exc)[:100]})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or "preset" not in doc:
        raise ValueError(f"{p}: not a mergebench preset file (needs format {FORMAT!r} and 'preset')")
    if "version" not in doc:
        raise ValueError(f"{p}: version: missing (a preset file has \"version\": {_VERSION})")
    if type(doc["version"]) is not int or doc["version"] not in VERSIONS:
        raise ValueError(f"{p}: version: unknown preset-file version {_shown(doc['version'])} "
                         f"(this package reads {', '.join(map(str, VERSIONS))})")
    return preset_from_dict(doc["preset"], where=f"{p}: preset")
