"""The evaluation protocol: shipped truths, batched rollouts, metrics and the results JSON.

One module per concern, every public name importable from here:

- :mod:`.protocol`: the protocols' sizes (:data:`PROTOCOLS`), the truth sets and their seed;
- :mod:`.rollouts`: the :class:`Policy` protocol and the seeded batched rollouts (local or on Ray);
- :mod:`.metrics`: the per-N metrics, both standard errors and the summary probe counts;
- :mod:`.results`: the results JSON schema, its validation and the results files;
- :mod:`.compat`: an env id resolved once into the config that travels, which envs the evaluator runs and whether
  an agent was made for one;
- :mod:`.evaluator`: :func:`evaluate`, an agent through a protocol into a results dict;
- :mod:`.resource`: :func:`evaluate_resource`, an agent on a resource task (its RMSE after the budget);
- :mod:`.tracking`: :func:`evaluate_tracking`, an agent on a tracking task (its MSE against a drifting truth).

Library code: ``interferometer_gym`` never imports ``baselines``; an agent is any :class:`Policy`
(see :mod:`.rollouts`).
"""

from ..families import CORE_MARGIN, EVALUATION_SEED
from ..files import jsonable
from .compat import (
    ACTING_MODES,
    EVALUATOR_KWARGS,
    agent_env_kwargs,
    built_variant,
    check_agent_variant,
    check_interferometer_env,
    describe_variant,
    resolve_env,
)
from .evaluator import evaluate
from .metrics import (
    CIRCULAR_CURVES,
    OUTLIER_FACTOR,
    SUMMARY_PROBES,
    curve_summary,
    holevo_curves,
    se_over_truths,
    se_repetitions_truths_fixed,
    summarise_curves,
    summary_probes,
)
from .protocol import (
    PROTOCOLS,
    TRUTH_SETS,
    TRUTHS_SEED,
    TruthSet,
    draw_truths,
    generate_truths,
    protocol_truths,
    truth_set_key,
    truths_path,
)
from .resource import evaluate_resource, resource_truths
from .results import (
    RESULTS_SCHEMA,
    SCHEMA_VERSION,
    VARIANT_FIELDS,
    load_results,
    results_to_json,
    save_results,
    validate_results,
)
from .rollouts import REWARD_KEY, Policy, check_policy, policy_actions, rollout_info, rollout_qloss
from .tracking import TrackingResult, evaluate_tracking, tracking_truths

__all__ = [
    "ACTING_MODES",
    "CIRCULAR_CURVES",
    "CORE_MARGIN",
    "EVALUATION_SEED",
    "EVALUATOR_KWARGS",
    "OUTLIER_FACTOR",
    "PROTOCOLS",
    "RESULTS_SCHEMA",
    "REWARD_KEY",
    "SCHEMA_VERSION",
    "SUMMARY_PROBES",
    "TRUTHS_SEED",
    "TRUTH_SETS",
    "VARIANT_FIELDS",
    "Policy",
    "TrackingResult",
    "TruthSet",
    "agent_env_kwargs",
    "built_variant",
    "check_agent_variant",
    "check_interferometer_env",
    "check_policy",
    "curve_summary",
    "describe_variant",
    "draw_truths",
    "evaluate",
    "evaluate_resource",
    "evaluate_tracking",
    "generate_truths",
    "holevo_curves",
    "jsonable",
    "load_results",
    "policy_actions",
    "protocol_truths",
    "resolve_env",
    "resource_truths",
    "results_to_json",
    "rollout_info",
    "rollout_qloss",
    "save_results",
    "se_over_truths",
    "se_repetitions_truths_fixed",
    "summarise_curves",
    "summary_probes",
    "tracking_truths",
    "truth_set_key",
    "truths_path",
    "validate_results",
]
