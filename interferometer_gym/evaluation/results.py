"""The results JSON: its schema, validation, and the files it is written to and read from.

Results of any env the evaluator runs validate: the shipped presets (their phase ranges as the family
table names them) and ``Interferometer-v0`` with a user model (any phase range name, e.g. ``"custom"``).
A resource env's results (``MultiPassMZ-v0``, ``Ramsey-v0``: ``resource.resource_results``) have a layout of their
own, :data:`~.resource.RESOURCE_RESULTS_SCHEMA`; :func:`validate_results` tells them apart by their env.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import jsonschema

from .. import GENERAL_ENV_IDS, RESOURCE_ENV_IDS
from ..families import EVALUATION_SEED, FAMILY_SPECS
from ..files import check_output, write_text
from ..loading import read_json
from .metrics import CIRCULAR_CURVES, METRICS, SUMMARY_PROBES, summary_probes
from .protocol import PROTOCOLS
from .resource import validate_resource_results

VARIANT_FIELDS = ("update", "device", "phase_range", "env_kwargs", "info")
#: Version of the results JSON layout; 2 added the standard errors of the strict mean.
SCHEMA_VERSION = 2


_NUMBER_LIST = re.compile(r"\[\s*((?:-?[0-9][0-9.eE+-]*,?\s*)+)\]")
_NUMBERS = {"type": "array", "items": {"type": "number"}, "minItems": 1}
_POSITIVE_INT = {"type": "integer", "minimum": 1}
_SUMMARY_ENTRY = {
    "type": "object",
    "required": list(METRICS),
    "properties": {m: {"type": "number", "minimum": 0} for m in METRICS},
    "additionalProperties": False,
}

#: The phase ranges a shipped env's results may name (a user model's, through ``Interferometer-v0``, any name).
_SHIPPED_RANGES = [
    {"if": {"required": ["env"], "properties": {"env": {"enum": list(spec.env_ids)}}},
     "then": {"properties": {"variant": {"properties": {"phase_range": {"enum": sorted(spec.phase_ranges)}}}}}}
    for spec in FAMILY_SPECS.values()
]

#: JSON schema of a results file (documented in docs/protocol.md).
RESULTS_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "interferometer_gym evaluation results",
    "type": "object",
    "required": ["schema_version", "env", "variant", "agent", "protocol", "seeds", "n_truths", "repetitions",
                 "n_probes", "bound", "outlier_factor", "curves", "summary", "wall_time_s", "package_version"],
    "additionalProperties": False,
    "properties": {
        "schema_version": {"const": SCHEMA_VERSION},
        "env": {"enum": sorted([*(env_id for spec in FAMILY_SPECS.values() for env_id in spec.env_ids),
                                *GENERAL_ENV_IDS])},
        "variant": {
            "type": "object",
            "required": list(VARIANT_FIELDS),
            "additionalProperties": False,
            "properties": {
                "update": {"type": "string", "minLength": 1},
                "device": {"type": "string", "minLength": 1},
                "phase_range": {"type": "string", "minLength": 1},  # a shipped family's: _SHIPPED_RANGES
                "env_kwargs": {"type": "object"},
                "info": {"type": "object"},
            },
        },
        "agent": {
            "type": "object",
            "required": ["name", "metadata"],
            "additionalProperties": False,
            "properties": {"name": {"type": "string", "minLength": 1}, "metadata": {"type": "object"}},
        },
        "protocol": {"enum": sorted(PROTOCOLS)},
        "seeds": {
            "type": "object",
            "required": ["truths", "evaluation"],
            "additionalProperties": False,
            "properties": {"truths": {"type": ["integer", "null"]},
                           "evaluation": {"type": "integer", "minimum": EVALUATION_SEED}},
        },
        "n_truths": _POSITIVE_INT,
        "repetitions": _POSITIVE_INT,
        "n_probes": _POSITIVE_INT,
        "bound": {"type": "number", "exclusiveMinimum": 0},
        "outlier_factor": {"type": "number", "exclusiveMinimum": 0},
        "curves": {
            "type": "object",
            "required": ["n", *METRICS],
            "additionalProperties": False,
            "properties": {"n": {"type": "array", "items": _POSITIVE_INT, "minItems": 1},
                           **{m: _NUMBERS for m in (*METRICS, *CIRCULAR_CURVES)}},
        },
        "summary": {
            "type": "object",
            "propertyNames": {"enum": [str(n) for n in SUMMARY_PROBES]},
            "additionalProperties": _SUMMARY_ENTRY,
        },
        "wall_time_s": {"type": "number", "minimum": 0},
        "package_version": {"type": "string"},
    },
    "allOf": _SHIPPED_RANGES,
}


def validate_results(results: Any, source: str = "results") -> None:
    """Raise ``ValueError`` naming the first problem when ``results`` does not follow :data:`RESULTS_SCHEMA`.

    Beyond the schema: every curve has ``n_probes`` entries, ``curves["n"]`` is ``1..n_probes``, every
    number is finite and every curve value non-negative, the summary holds exactly the probe counts of
    :data:`SUMMARY_PROBES` up to ``n_probes``, and the file agrees with itself (:func:`check_consistent`).
    A resource env's results are checked by :func:`~.resource.validate_resource_results`.
    """
    if isinstance(results, dict) and results.get("env") in RESOURCE_ENV_IDS:
        validate_resource_results(results, source)
        return
    version = results.get("schema_version", SCHEMA_VERSION) if isinstance(results, dict) else SCHEMA_VERSION
    if version != SCHEMA_VERSION:
        # checked first: an older file fails many fields, and its version says why
        raise ValueError(f"{source} is not a valid results file: schema_version is {version!r}, this version of "
                         f"interferometer_gym reads schema_version {SCHEMA_VERSION}; evaluate the agent again "
                         "(scripts/make_results.py --overwrite-stale re-evaluates invalid files)")
    validator = jsonschema.Draft202012Validator(RESULTS_SCHEMA)
    error = jsonschema.exceptions.best_match(validator.iter_errors(results))
    if error is not None:
        where = "/".join(str(p) for p in error.absolute_path) or "(top level)"
        raise ValueError(f"{source} is not a valid results file: at {where}: {error.message}")
    where = _non_finite(results)
    if where is not None:
        raise ValueError(f"{source} is not a valid results file: at {where}: NaN or infinity (not valid JSON)")
    n_probes = results["n_probes"]
    for key, curve in results["curves"].items():
        if len(curve) != n_probes:
            raise ValueError(f"{source}: curves/{key} has {len(curve)} entries, expected n_probes = {n_probes}")
        bad = [i for i, value in enumerate(curve) if value < 0]
        if bad:
            raise ValueError(f"{source}: curves/{key} holds {len(bad)} negative values (first at index {bad[0]}: "
                             f"{curve[bad[0]]})")
    if results["curves"]["n"] != list(range(1, n_probes + 1)):
        raise ValueError(f"{source}: curves/n must be 1..{n_probes}")
    expected = sorted(str(n) for n in summary_probes(n_probes))
    if sorted(results["summary"]) != expected:
        raise ValueError(f"{source}: summary must hold N = {expected}, got {sorted(results['summary'])}")
    check_consistent(results, source)


#: Each curve divided by the bound per probe (``bound / N``): the pairs :func:`check_consistent` compares.
_OVER_BOUND = {"paper_metric": "paper_metric_over_bound", "strict_mean": "strict_mean_over_bound",
               "strict_mean_se": "strict_mean_over_bound_se"}


def check_consistent(results: dict[str, Any], source: str = "results") -> None:
    """Raise ``ValueError`` naming the field where a results file disagrees with itself (an edited file).

    The summary is recomputed from the curves (``summary[N][metric]`` is ``curves[metric][N - 1]``, exactly,
    as :func:`~.metrics.curve_summary` writes it), and each ``*_over_bound`` curve from its own curve
    (``value * N / bound``, to 1e-9 relative). A file holds the curves, not the runs behind them, so a file
    whose curves were all edited consistently cannot be told from an honest one.
    """
    curves = results["curves"]
    for n, row in results["summary"].items():
        for metric, value in row.items():
            if value != curves[metric][int(n) - 1]:
                raise ValueError(f"{source}: summary/{n}/{metric} is {value}, but the file's own curves/{metric} "
                                 f"give {curves[metric][int(n) - 1]} at N = {n}: the summary disagrees with the "
                                 "curves (an edited file?); evaluate the agent again")
    for metric, over in _OVER_BOUND.items():
        for i, (value, scaled) in enumerate(zip(curves[metric], curves[over], strict=True)):
            if not math.isclose(value * (i + 1) / results["bound"], scaled, rel_tol=1e-9, abs_tol=1e-300):
                raise ValueError(f"{source}: curves/{over} is {scaled} at N = {i + 1}, but curves/{metric} "
                                 f"x N / bound gives {value * (i + 1) / results['bound']} (an edited file?)")


def _non_finite(value: Any, where: str = "") -> str | None:
    """Path (``a/b/3``) of the first NaN or infinite number in a JSON-like value, or None."""
    if isinstance(value, float):
        return None if math.isfinite(value) else where or "(top level)"
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        found = _non_finite(item, f"{where}/{key}" if where else str(key))
        if found is not None:
            return found
    return None


def results_to_json(results: dict[str, Any]) -> str:
    """The results as indented JSON text, each list of numbers (a curve) on one line."""
    text = json.dumps(results, indent=1, allow_nan=False)  # bare NaN / Infinity are not JSON
    return _NUMBER_LIST.sub(lambda m: "[" + ", ".join(m.group(1).split()).replace(",,", ",") + "]", text) + "\n"


def save_results(results: dict[str, Any], path: str | Path, overwrite: bool = False) -> Path:
    """Validate and write a results file, atomically (``files.write_text``); refuses to replace an existing
    file unless ``overwrite``. A failed write leaves the old file (or no file) in place."""
    path = Path(path)
    validate_results(results, source="results to save")
    check_output(path, overwrite, create_parent=True)
    return write_text(path, results_to_json(results), overwrite, create_parent=True)


def load_results(path: str | Path) -> dict[str, Any]:
    """Read and validate a results file."""
    path = Path(path)
    results = read_json(path, "results")
    validate_results(results, source=str(path))
    return results
