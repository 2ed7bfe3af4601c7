"""One ``.npz`` file per trained network: layer weights and biases, extra arrays, JSON metadata.

Keys: ``weight_i`` and ``bias_i`` for each layer ``i``, any extra arrays (e.g. the NN ``prior``),
and ``metadata_json`` holding ``kind`` (which class wrote it), ``version``, ``n_layers`` and the
network's own metadata. Shared by :class:`~.nn_posterior.NNPosterior` and
:class:`~.surrogate.SurrogateLikelihood`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import open_for_writing, open_npz

__all__ = ["load_network", "save_network"]

FILE_VERSION = 1


def save_network(path: str | Path, kind: str, weights: list[np.ndarray], biases: list[np.ndarray],
                 metadata: dict[str, Any], overwrite: bool = False, **extra: np.ndarray) -> Path:
    """Write a network file; refuse (``FileExistsError``) to replace a file unless ``overwrite``."""
    path = Path(path)
    arrays = dict(extra)
    for i, (w, b) in enumerate(zip(weights, biases)):
        arrays[f"weight_{i}"], arrays[f"bias_{i}"] = w, b
    header = {"kind": kind, "version": FILE_VERSION, "n_layers": len(weights), **metadata}
    arrays["metadata_json"] = np.array(json.dumps(header))
    with open_for_writing(path, overwrite, binary=True) as handle:
        np.savez_compressed(handle, **arrays)
    return path


def load_network(path: str | Path, kind: str, extra: tuple[str, ...] = ()) -> tuple[list, list, dict, dict]:
    """``(weights, biases, extra arrays, metadata)`` of a file written by :func:`save_network` for ``kind``."""
    path = Path(path)
    with open_npz(path, kind) as archive:
        if "metadata_json" not in archive.files:
            raise ValueError(f"{path} is not a {kind} file (no metadata_json)")
        meta = json.loads(str(archive["metadata_json"]))
        if meta.pop("kind", None) != kind or meta.pop("version", None) != FILE_VERSION:
            raise ValueError(f"{path} is not a version-{FILE_VERSION} {kind} file")
        n_layers = meta.pop("n_layers")
        missing = [k for k in (*extra, *(f"weight_{i}" for i in range(n_layers))) if k not in archive.files]
        if missing:
            raise ValueError(f"{path} lacks arrays {missing}")
        weights = [archive[f"weight_{i}"] for i in range(n_layers)]
        biases = [archive[f"bias_{i}"] for i in range(n_layers)]
        return weights, biases, {k: archive[k] for k in extra}, meta
