"""One ``.npz`` file per trained network: layer weights and biases, extra arrays, JSON metadata.

Keys: ``weight_i`` and ``bias_i`` for each layer ``i``, any extra arrays (e.g. the NN ``prior``),
and ``metadata_json`` holding ``kind`` (which class wrote it), ``version``, ``n_layers`` and the
network's own metadata. Shared by :class:`~.nn_posterior.NNPosterior` and
:class:`~.surrogate.SurrogateLikelihood`.

Loading checks every array's header before reading it (``interferometer_gym.loading``): ``weight_i``
is a 2-D float array ``(out, in)`` whose ``in`` is the previous layer's ``out``, ``bias_i`` has shape
``(out,)``, each extra array holds one float per output unit; no value may be NaN or infinite. Any
problem raises :class:`~interferometer_gym.loading.FileFormatError` naming the file.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import family_model, open_for_writing
from ..loading import FileFormatError, open_npz

__all__ = ["load_network", "network_file_problems", "save_network"]

FILE_VERSION = 1


def save_network(path: str | Path, kind: str, weights: list[np.ndarray], biases: list[np.ndarray],
                 metadata: dict[str, Any], overwrite: bool = False, **extra: np.ndarray) -> Path:
    """Write a network file; refuse (``FileExistsError``) to replace a file unless ``overwrite``.

    Raises ``ValueError`` before writing when the layers would not load back: the lists differ in length,
    or a layer's shapes do not chain (the checks :func:`load_network` makes).
    """
    path = Path(path)
    if not weights or len(weights) != len(biases):
        raise ValueError(f"a network needs one bias per weight matrix and at least one layer, got {len(weights)} "
                         f"weight matrices and {len(biases)} biases")
    arrays = dict(extra)
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        w, b = np.asarray(w), np.asarray(b)
        if w.ndim != 2 or b.shape != (w.shape[0],) or (i and w.shape[1] != weights[i - 1].shape[0]):
            raise ValueError(f"layer {i}: weight shape {w.shape} and bias shape {b.shape} do not make a layer "
                             "(out, in) with bias (out,) whose in is the previous layer's out")
        arrays[f"weight_{i}"], arrays[f"bias_{i}"] = w, b
    header = {"kind": kind, "version": FILE_VERSION, "n_layers": len(weights), **metadata}
    arrays["metadata_json"] = np.array(json.dumps(header))
    with open_for_writing(path, overwrite, binary=True) as handle:
        np.savez_compressed(handle, **arrays)
    return path


def load_network(path: str | Path, kind: str, extra: tuple[str, ...] = (), required: tuple[str, ...] = (),
                 family: str | None = None) -> tuple[list, list, dict, dict]:
    """``(weights, biases, extra arrays, metadata)`` of a file written by :func:`save_network` for ``kind``.

    The metadata must hold ``family`` ("MZ" | "FourArm"; equal to ``family`` when given) and
    the keys in ``required``. See the module docstring for the checks on the arrays.
    """
    path = Path(path)
    with open_npz(path, kind) as archive:
        if "metadata_json" not in archive:
            raise archive.error(f"not a {kind} file (no metadata_json)")
        meta = archive.read_json("metadata_json")
        if not isinstance(meta, dict):
            raise archive.error(f"metadata_json must hold a JSON object, got {type(meta).__name__}")
        version = meta.pop("version", None)
        if meta.pop("kind", None) != kind or type(version) is not int or version != FILE_VERSION:
            raise archive.error(f"not a version-{FILE_VERSION} {kind} file")
        missing = [key for key in ("n_layers", "family", *required) if key not in meta]
        if missing:
            raise archive.error(f"metadata lacks keys {missing}")
        try:
            family_model(meta["family"], "metadata family")
        except ValueError as err:
            raise archive.error(str(err)) from None
        if family is not None and meta["family"] != family:
            raise archive.error(f"it is a network for family {meta['family']}, not {family}")
        n_layers = meta.pop("n_layers")
        if type(n_layers) is not int or not 1 <= n_layers <= len(archive.keys) // 2:
            raise archive.error(f"n_layers must be an integer from 1 to half its {len(archive.keys)} arrays, "
                                f"got {n_layers!r}")
        names = [name for i in range(n_layers) for name in (f"weight_{i}", f"bias_{i}")]
        missing = [name for name in (*names, *extra) if name not in archive]
        if missing:
            raise archive.error(f"lacks arrays {missing}")
        weights, biases = [], []
        for i in range(n_layers):
            n_in = weights[-1].shape[0] if weights else None
            weights.append(archive.read(f"weight_{i}", "f", (None, n_in), finite=True))
            biases.append(archive.read(f"bias_{i}", "f", (weights[-1].shape[0],), finite=True))
        n_out = weights[-1].shape[0]
        arrays = {name: archive.read(name, "f", (n_out,), finite=True) for name in extra}
        return weights, biases, arrays, meta


@contextmanager
def network_file_problems(path: str | Path, kind: str) -> Iterator[None]:
    """Turn a ``ValueError`` or ``TypeError`` raised while building a network from a file into a
    :class:`~interferometer_gym.loading.FileFormatError` naming the file."""
    try:
        yield
    except FileFormatError:
        raise
    except (ValueError, TypeError) as err:
        raise FileFormatError(f"{path}: {kind} file: {err}") from None
