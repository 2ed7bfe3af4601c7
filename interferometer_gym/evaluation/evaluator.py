"""The evaluator: an agent through a protocol, into a results dict (``docs/design.md`` §7)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .. import __version__
from ..distributed import check_backend
from ..families import EVALUATION_SEED
from ..files import jsonable
from ..validation import check_array, check_choice, check_int
from .compat import built_variant, check_agent_variant, resolve_env
from .metrics import OUTLIER_FACTOR, curve_summary, holevo_curves, summarise_curves
from .protocol import PROTOCOLS, TRUTHS_SEED, protocol_truths
from .results import SCHEMA_VERSION, VARIANT_FIELDS
from .rollouts import Policy, check_policy, rollout_info


def evaluate(
    agent: Policy,
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    protocol: str = "core",
    *,
    agent_name: str | None = None,
    seed: int = EVALUATION_SEED,
    n_truths: int | None = None,
    repetitions: int | None = None,
    n_probes: int | None = None,
    batch_size: int = 500,
    progress: bool = False,
    truths: np.ndarray | None = None,
    truths_seed: int | None = None,
    backend: str = "local",
    num_workers: int | None = None,
) -> dict[str, Any]:
    """Evaluate an agent with a protocol and return the results dict (schema :data:`RESULTS_SCHEMA`).

    ``n_truths`` (the first truths of the shipped set), ``repetitions`` and ``n_probes`` shrink the
    protocol for quick checks; the results record the sizes used and the leaderboard shows them.
    ``env_kwargs`` are the env's variant kwargs (``update``, ``device``, ``phase_range``, ...); the acting
    modes the agent's metadata records complete them (:func:`agent_env_kwargs`) and are recorded with them.
    ``backend="ray"`` with ``num_workers`` runs the episodes on Ray (same results; see :func:`rollout_info`).
    ``truths`` (shape ``(n, k)``) replaces the shipped truth set, e.g. for ``Interferometer-v0`` with a
    user model (see :func:`draw_truths`); the metrics need the model's bound (``quantum_fisher_information``).
    ``truths_seed`` is the seed they were drawn from, recorded as ``seeds.truths`` (truths passed without it
    record None; the shipped set records :data:`TRUTHS_SEED`).
    """
    check_policy(agent)  # before building the env
    check_backend(backend, num_workers)
    # the id and kwargs resolved once; the truths, the variant, the agent check and the rollouts read the config
    config, env_kwargs = resolve_env(agent, env_id, env_kwargs)  # with the modes the agent acts in (ACTING_MODES)
    check_int("seed (evaluation seeds; training uses smaller ones)", seed, low=EVALUATION_SEED)
    sizes = dict(PROTOCOLS[check_choice("protocol", protocol, PROTOCOLS)])
    if truths is not None:
        truths = check_array("truths", truths)
        sizes["n_truths"] = len(truths)
    for name, value in (("n_truths", n_truths), ("repetitions", repetitions), ("n_probes", n_probes)):
        if value is not None:
            sizes[name] = check_int(name, value, low=1, high=sizes[name])
    if sizes["n_truths"] * sizes["repetitions"] < 2:
        raise ValueError("the protocol needs at least two runs (n_truths x repetitions >= 2): "
                         "a single run has no standard error to report")
    variant, _ = built_variant(config, env_kwargs)  # the env built once, to describe it (describe_variant)
    if variant["bound"] is None:
        raise ValueError(f"{env_id}: the model has no quantum_fisher_information(), so there is no bound to report "
                         f"the metrics against; implement it, or use rollout_qloss for the raw Qloss")
    check_agent_variant(agent, config, variant)
    shipped_truths = truths is None
    if shipped_truths:
        if truths_seed is not None:
            raise ValueError("truths_seed records the seed of truths passed with truths=; the shipped set's is "
                             f"TRUTHS_SEED = {TRUTHS_SEED}")
        truths = protocol_truths(config, protocol, variant["phase_range"])
    truths = truths[: sizes["n_truths"]]

    start = time.perf_counter()
    # on a circle (docs/design.md §16) the Qloss is the wrapped one, and the Holevo variance is reported beside it
    keys = ("qloss", "estimate", "true_phase") if variant["circular"] else ("qloss",)
    runs = rollout_info(agent, config, None, truths, sizes["repetitions"], seed, n_probes=sizes["n_probes"],
                        batch_size=batch_size, progress=progress, keys=keys, backend=backend, num_workers=num_workers)
    wall_time = time.perf_counter() - start

    curves = summarise_curves(runs["qloss"], variant["bound"])
    if variant["circular"]:
        curves.update(holevo_curves(runs["estimate"], runs["true_phase"], variant["bound"]))
    metadata = jsonable(getattr(agent, "metadata", None) or {})
    name = agent_name or metadata.get("name") or type(agent).__name__
    return {
        "schema_version": SCHEMA_VERSION,
        "env": config.env_id,
        "variant": {k: variant[k] for k in VARIANT_FIELDS},
        "agent": {"name": str(name), "metadata": metadata},
        "protocol": protocol,
        "seeds": {"truths": TRUTHS_SEED if shipped_truths else truths_seed, "evaluation": int(seed)},
        **sizes,
        "bound": variant["bound"],
        "outlier_factor": OUTLIER_FACTOR,
        "curves": {key: value.tolist() for key, value in curves.items()},
        "summary": curve_summary(curves),
        "wall_time_s": wall_time,
        "package_version": __version__,
    }
