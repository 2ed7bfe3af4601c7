"""The protocols and their truth sets.

Protocols (``docs/design.md`` §7, documented in ``docs/protocol.md``):

- ``core``: 100 truths, 30 repetitions each, N = 100 probes. FourArm truths uniform in
  ``[0.3, pi - 0.3]^3``; MZ truths uniform in ``[0.3, pi - 0.3]`` (``phase_range="half"``) or
  ``[0.3, 2 pi - 0.3]`` (``phase_range="full"``).
- ``paper``: the same sizes with truths uniform in ``(0, pi]^3`` (MZ half: ``(0, pi]``; MZ full keeps the
  paper's Fig. 2c range ``[0.3, 2 pi - 0.3]``).

The truths are drawn once from :data:`TRUTHS_SEED` by :func:`generate_truths` and shipped in
``interferometer_gym/data/truths/truths.json`` (written by ``scripts/make_truths.py``). The truth ranges,
the margin and the seed boundary live in the family table, :mod:`interferometer_gym.families`.

Any env, ``Interferometer-v0`` with a user model included, is evaluated with truths passed
explicitly (``evaluate(..., truths=...)``, e.g. from :func:`draw_truths`, uniform in the box less
:data:`CORE_MARGIN`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..envs.config import EnvConfig
from ..families import CORE_MARGIN, FAMILY_SPECS, Family, FamilySpec, bare_env_id, family_of_env
from ..loading import read_json
from ..validation import check_choice, check_positive_int, check_seed

#: Published seed of the shipped truths.
TRUTHS_SEED = 20_240_531
#: Protocol sizes: truths, repetitions per truth, probes per episode.
PROTOCOLS: dict[str, dict[str, int]] = {
    "core": {"n_truths": 100, "repetitions": 30, "n_probes": 100},
    "paper": {"n_truths": 100, "repetitions": 30, "n_probes": 100},
}
TRUTHS_FILE = "truths.json"


@dataclass(frozen=True)
class TruthSet:
    """How one shipped truth set is drawn: ``n`` points uniform per axis in an interval.

    ``interval="[)"`` draws ``low + (high - low) u``; ``"(]"`` draws ``high - (high - low) u`` with
    ``u`` uniform in ``[0, 1)``, so the paper's box ``(0, pi]`` excludes 0 exactly. ``stream`` picks the
    generator ``np.random.default_rng([TRUTHS_SEED, stream])``, so each set is reproducible on its own.
    """

    env_id: str
    phase_range: str
    protocol: str
    low: float
    high: float
    interval: str
    stream: int
    n_truths: int = 100

    @property
    def n_phases(self) -> int:
        return family_of_env(self.env_id).at(self.phase_range).n_phases


def truth_set_key(env: str | EnvConfig, protocol: str, phase_range: str | None = None) -> str:
    """Key of a truth set, ``"<env_id>/<phase_range>/<protocol>"``; ``None`` means the env's default range.

    ``env`` is an env id or a resolved :class:`~interferometer_gym.envs.config.EnvConfig` (read, not parsed again).
    Every version of a preset id shares its truths (``FourArm-v1``'s are ``FourArm-v0``'s). An env without shipped
    truths (``Interferometer-v0``, a tracking task, any other id) raises ``ValueError`` saying to pass truths.
    """
    spec = _shipped_family(env)
    check_choice("protocol", protocol, PROTOCOLS)
    return f"{spec.env_id}/{spec.at(phase_range).phase_range}/{protocol}"


def _shipped_family(env: str | EnvConfig) -> FamilySpec:
    """The family whose truth sets ``env`` (an id or a config) shares; ``ValueError`` for an env without any."""
    if isinstance(env, EnvConfig):
        if env.task is None and env.kind in FAMILY_SPECS:
            return FAMILY_SPECS[env.kind]
        env = env.env_id
    shipped = sorted(env_id for spec in FAMILY_SPECS.values() for env_id in spec.env_ids)
    if not isinstance(env, str) or bare_env_id(env) not in shipped:
        raise ValueError(f"{env!r} has no shipped truth set (those exist for {shipped}); pass truths= explicitly, "
                         f"e.g. truths=draw_truths(env.unwrapped.variant.family, 100, seed=0) (uniform in the box "
                         f"less the core margin)")
    return family_of_env(env)


def _truth_sets() -> dict[str, TruthSet]:
    """The core and paper truth sets of every family and phase range of the table."""
    sets = []
    for spec in FAMILY_SPECS.values():
        for name, box in spec.phase_ranges.items():
            core_stream, paper_stream = box.streams
            sets.append(TruthSet(spec.env_id, name, "core", box.low + CORE_MARGIN, box.high - CORE_MARGIN, "[)",
                                 core_stream))
            sets.append(TruthSet(spec.env_id, name, "paper", *box.paper_truths, paper_stream))
    return {truth_set_key(s.env_id, s.protocol, s.phase_range): s for s in sorted(sets, key=lambda s: s.stream)}


#: Every shipped truth set by key.
TRUTH_SETS: dict[str, TruthSet] = _truth_sets()


def generate_truths(key: str, seed: int = TRUTHS_SEED) -> np.ndarray:
    """Draw the truth set ``key`` (see :data:`TRUTH_SETS`) from ``seed``: shape ``(n_truths, k)``."""
    if key not in TRUTH_SETS:
        raise ValueError(f"unknown truth set {key!r}; valid: {sorted(TRUTH_SETS)}")
    spec = TRUTH_SETS[key]
    u = np.random.default_rng([seed, spec.stream]).random((spec.n_truths, spec.n_phases))
    width = spec.high - spec.low
    return spec.low + width * u if spec.interval == "[)" else spec.high - width * u


def truths_path() -> Path:
    """Path of the shipped truths file."""
    return Path(str(resources.files("interferometer_gym") / "data" / "truths" / TRUTHS_FILE))


@lru_cache(maxsize=1)
def _shipped_truths() -> dict[str, Any]:
    path = truths_path()
    if not path.exists():
        raise FileNotFoundError(f"shipped truths {path} are missing; run scripts/make_truths.py")
    return read_json(path, "truths")


def protocol_truths(env: str | EnvConfig, protocol: str, phase_range: str | None = None) -> np.ndarray:
    """The shipped truths of a protocol, shape ``(100, k)`` (a fresh copy); ``env`` as for :func:`truth_set_key`."""
    key = truth_set_key(env, protocol, phase_range)
    data = _shipped_truths()
    if key not in data["sets"]:
        raise ValueError(f"truth set {key!r} is not in the shipped file {truths_path()}")
    return np.array(data["sets"][key]["truths"], dtype=float)


def draw_truths(family: Family, n_truths: int, seed: int, margin: float = CORE_MARGIN) -> np.ndarray:
    """``n_truths`` truths uniform in the family's box shrunk by ``margin`` on each side, shape ``(n_truths, k)``.

    The truths of any env (``env.unwrapped.variant.family``), a user model's included.
    """
    n_truths = check_positive_int("n_truths", n_truths)
    low, high = family.truth_box(margin, "margin")
    return low + (high - low) * np.random.default_rng(check_seed("seed", seed)).random((n_truths, family.n_phases))