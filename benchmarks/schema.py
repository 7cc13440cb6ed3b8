"""The JSON layout of a suite report (``python -m benchmarks run``) and its checker.

:data:`SCHEMA` is plain data: a dict maps required keys to their schemas, a one-item list is a
list whose every element has that item's schema, a type or a tuple of types is an
``isinstance`` check (``bool`` is never accepted as a number), ``None`` in a tuple allows null.
:func:`validate` returns nothing or raises naming every mismatch by its path.
"""

from __future__ import annotations

from typing import Any

Number = (int, float)
OptNumber = (int, float, type(None))
OptStr = (str, type(None))

#: One timed case.
RECORD: dict[str, Any] = {
    "group": str,  # encoder | fusion | select_action | train_step | transform | ensembler
    "name": str,
    "dtype": str,  # fp32 | bf16
    "batch": int,
    "median_ms": Number,
    "min_ms": Number,
    "max_ms": Number,
    "repeats": int,
    "gflop": OptNumber,  # FlopCounterMode, 2 per multiply-accumulate; null where not counted
    "fraction_of_peak": OptNumber,  # achieved GFLOP/s over the measured peak of dtype
    "lerobot_median_ms": OptNumber,  # the interleaved LeRobot peer's median, where it has one
    "speedup_vs_lerobot": OptNumber,  # lerobot_median_ms / median_ms
    "note": OptStr,
}

SCHEMA: dict[str, Any] = {
    "schema_version": int,
    "created_utc": str,
    "mode": str,  # full | quick | smoke
    "device": str,
    "machine": {
        "cpu": str,
        "cpu_flags": [str],  # the bf16 / AMX / AVX-512 flags torch sees
        "threads": int,
        "torch": str,
        "gpu": OptStr,
        "load_average": [Number],  # at the start and end of the run: 1-minute averages
        "python": str,
    },
    "sizes": dict,
    "peak_gflop_per_s": {"fp32": Number, "bf16": OptNumber},
    "lerobot": {"available": bool, "note": str, "version": OptStr},
    "results": [RECORD],
    "notes": [str],
    "wall_s": Number,
}

SCHEMA_VERSION = 1


def _check(value: Any, schema: Any, path: str, problems: list[str]) -> None:
    if isinstance(schema, dict):
        if not isinstance(value, dict):
            problems.append(f"{path}: expected an object, got {type(value).__name__}")
            return
        for key, sub in schema.items():
            if key not in value:
                problems.append(f"{path}.{key}: missing")
            else:
                _check(value[key], sub, f"{path}.{key}", problems)
        return
    if isinstance(schema, list):
        if not isinstance(value, list):
            problems.append(f"{path}: expected a list, got {type(value).__name__}")
            return
        for i, item in enumerate(value):
            _check(item, schema[0], f"{path}[{i}]", problems)
        return
    types = schema if isinstance(schema, tuple) else (schema,)
    if isinstance(value, bool) and bool not in types:
        problems.append(f"{path}: expected {_names(types)}, got a bool")
    elif not isinstance(value, types):
        problems.append(f"{path}: expected {_names(types)}, got {type(value).__name__}")


def _names(types: tuple[type, ...]) -> str:
    return " or ".join("null" if t is type(None) else t.__name__ for t in types)


def validate(report: Any) -> None:
    """Check ``report`` against :data:`SCHEMA`.

    Raises:
        ValueError: listing every missing key and wrong type by its path (``$.results[3].name``).
    """
    problems: list[str] = []
    _check(report, SCHEMA, "$", problems)
    if not problems and report["schema_version"] != SCHEMA_VERSION:
        problems.append(
            f"$.schema_version: expected {SCHEMA_VERSION}, got {report['schema_version']}"
        )
    if problems:
        raise ValueError("benchmark report does not match the schema:\n  " + "\n  ".join(problems))
