"""Env variants: one place that turns env kwargs into (device, likelihood proxy, particles).

An env is a device + a belief + a reward. Everything that differs between configurations lives in
a :class:`~interferometer_gym.variant.Variant`, built by :func:`make_variant` from a
:class:`~interferometer_gym.families.Family` (a preset's, from the family table, or a user model's
for ``Interferometer-v0``) and the env kwargs.
New update variants register a builder in :data:`UPDATE_BUILDERS`; new named devices in
:data:`DEVICE_BUILDERS`.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

from ..calibration import CalibrationData, RecordedDevice
from ..devices import CHIP_SEED, Device, IdealDevice, make_chip
from ..families import ENV_VERSIONS, FAMILIES, FAMILY_SPECS, Family, family_spec
from ..learned import builders as _learned
from ..likelihoods import ModelLikelihood
from ..validation import check_choice, check_float, check_mapping
from ..variant import CALIBRATION, Variant, default_resample, particle_layout

#: The ``update`` and ``device`` kwargs of the preset env cards (``{update}`` in a card, filled by
#: ``envs.base``): the update variants and named devices are this module's tables.
UPDATE_CARD = """- ``update`` (``"likelihood"``): how the belief is updated. ``"likelihood"``: the ideal model's
  likelihood (mismatched when the device is not ideal); ``"learned"``: the paper's NN posterior
  trained on a calibration grid; ``"frequency"``: the grid's outcome frequencies (paper's
  "approx", ``update_options={"smoothing": alpha}`` for additive smoothing); ``"surrogate"``: a
  smooth network ``P(d | theta)`` trained on the grid, read from its table on a fine grid when the
  calibration grid is periodic (``update_options={"evaluation": "network"}``: the network itself);
  ``"device"``: the device's own likelihood (an oracle for simulated devices). ``learned`` and
  ``frequency`` read their table at each particle: on ``-v0`` the particles are the calibration grid's
  points in the box, fixed (``particles="calibration"``, the paper; a particle kwarg that does not apply is
  an error), on ``-v1`` a cloud of ``n_particles`` random particles that moves and is resampled, reading the
  table between grid points (``particles="random"``, ``update_options={"interpolation": "linear"}`` by
  default). Defaults come from the calibration data and networks shipped in the package; see
  ``interferometer_gym.learned.builders``.
- ``device`` (``"ideal"``): where outcomes come from: ``"ideal"``, ``"imperfect"`` (the published
  simulated chip, ``interferometer_gym.devices.make_chip(CHIP_SEED)``), a ``Device`` object, or a
  ``CalibrationData`` recording (outcomes drawn from its frequencies at the nearest grid point).
"""

#: The ``resample`` kwarg of every env card (``{resample}``).
RESAMPLE_CARD = f"""- ``resample`` (None): how the particle cloud is renewed when its effective sample size falls under
  ``M / 2`` (``interferometer_gym.beliefs.RESAMPLERS``; docs/design.md §5.2). ``"liu_west"``: multinomial
  resampling to uniform weights, then the Liu-West move (``a = 0.98``); ``"soft_liu_west"``: systematic
  resampling from ``q = w / 2 + 1 / (2 M)``, keeping the weights ``w / q``, then the same move; ``True`` is
  ``"liu_west"``, ``False`` turns resampling off. None: the id's version's resampler for random particles
  ({", ".join(f'``"{v.resample}"`` on ``-v{n}``' for n, v in ENV_VERSIONS.items())}), off for a grid (the
  default on ``MZ-v2``'s circle). The grid-table updates (``learned``, ``frequency``) never resample and take no
  ``resample``.
"""

#: The v2 entry of the version history (MZ only: the one family whose box is a circle).
V2_CARD = """- v2 (``MZ-v2``; the one family with a box that is one period of the phase): circular statistics on MZ's
  full range ``[0, 2 pi)`` (docs/design.md §16). The estimate is the posterior's circular mean, the loss
  (``qloss``, the log rewards that read the truth, the evaluation) the wrapped squared error, the spread in the
  observation ``E wrap(phi - estimate)^2``, the Liu-West move wraps around the circle, and ``particles=None``
  means ``"grid"``: the exact posterior (1000 points, exact for up to 998 probes). The evaluation adds the Holevo
  variance of the errors (``holevo_variance`` curves). Spaces, physics and kwargs are v1's (agents of v0 and v1
  act on v2); on the half range ``[0, pi]``, no circle, v2 is v1. Why: on the full range v1's estimate and
  loss are Euclidean, so a posterior whose mass lies at both ends of the box (``0 = 2 pi``) has its estimate
  in the middle, as far from the truth as a point can be, and is scored at that distance: on the core truths
  the exact posterior scores worse than a particle cloud. The metric was wrong, not the filter. The A/B (random
  feedback, N = 100; strict mean loss over the bound ``1 / N`` with its standard error, for the env's filter and
  for the exact posterior computed independently from the same episodes' controls and outcomes (4096 points),
  each scored with the version's loss, and their paired difference; the Holevo variance of the errors over the
  bound; the runs whose two estimates lie more than 1e-3 rad apart; ``python scripts/exact_posterior.py
  --card``; own truths: 100 uniform in the core box from seed 11 (12), 10 repetitions seeded from
  2 x (3 x) ``EVALUATION_SEED``; the rows of one truth set and filter layout share their episodes, a cloud's
  and a grid's do not):

  | filter, truths (runs) | env | exact posterior | exact - env | Holevo env / exact | apart > 1e-3 rad |
  |---|---|---|---|---|---|
  | v1 cloud, core (3000) | 1.118 +- 0.029 | 1.195 +- 0.087 | +0.077 +- 0.083 | 1.125 / 1.186 | 2761 (92.0%) |
  | v1 grid, core (3000) | 1.522 +- 0.197 | 1.522 +- 0.197 | +0.000 +- 0.000 | 1.447 / 1.447 | 0 (0.0%) |
  | v2 grid, core (3000) | 1.121 +- 0.030 | 1.121 +- 0.030 | +0.000 +- 0.000 | 1.127 / 1.127 | 0 (0.0%) |
  | v2 cloud, core (3000) | 1.138 +- 0.031 | 1.121 +- 0.031 | -0.017 +- 0.004 | 1.144 / 1.127 | 2679 (89.3%) |
  | v1 cloud, own truths 11 (1000) | 1.163 +- 0.052 | 1.144 +- 0.055 | -0.019 +- 0.033 | 1.168 / 1.150 | 911 (91.1%) |
  | v1 grid, own truths 11 (1000) | 1.014 +- 0.047 | 1.014 +- 0.047 | +0.000 +- 0.000 | 1.019 / 1.019 | 0 (0.0%) |
  | v2 grid, own truths 11 (1000) | 1.043 +- 0.048 | 1.043 +- 0.048 | +0.000 +- 0.000 | 1.048 / 1.048 | 0 (0.0%) |
  | v2 cloud, own truths 11 (1000) | 1.144 +- 0.054 | 1.135 +- 0.054 | -0.009 +- 0.009 | 1.145 / 1.135 | 894 (89.4%) |
  | v1 cloud, own truths 12 (1000) | 1.159 +- 0.054 | 1.099 +- 0.052 | -0.060 +- 0.019 | 1.166 / 1.105 | 907 (90.7%) |
  | v1 grid, own truths 12 (1000) | 1.085 +- 0.047 | 1.085 +- 0.047 | +0.000 +- 0.000 | 1.087 / 1.087 | 0 (0.0%) |
  | v2 grid, own truths 12 (1000) | 1.088 +- 0.047 | 1.088 +- 0.047 | +0.000 +- 0.000 | 1.091 / 1.091 | 0 (0.0%) |
  | v2 cloud, own truths 12 (1000) | 1.134 +- 0.052 | 1.121 +- 0.052 | -0.012 +- 0.008 | 1.139 / 1.126 | 906 (90.6%) |

  On v1 and the core truths the exact grid posterior scores 1.52 against the cloud's 1.12, with a standard error
  six times the cloud's: a few runs, scored in the middle of the box, decide its mean (on our own truths,
  without such runs, the grid is the better filter). On v2 the same grid scores 1.12 +- 0.03, its tail gone. On
  our own truths, where no posterior reaches both ends, the two metrics nearly agree on the same episodes (v2
  grid 1.043 against v1 grid 1.014, 1.088 against 1.085): the circular mean minimises the expected
  ``1 - cos`` of the error, not its wrapped square, whose minimiser the Euclidean mean is when nothing wraps.
  On v2 the exact posterior is at least as good as the cloud on the same episodes (the paired difference is
  negative on every truth set, 4 standard errors on the core truths), and the env's default estimate is the
  exact posterior's within 1e-3 rad in every run (0 of 5000; under 0.1% at 95% confidence on the core set's
  3000 alone); a cloud's is not, in about 90% of runs (the Monte Carlo error of a 1000-particle mean is about
  ``std / 30``, a few mrad at N = 100).
"""

#: The version history of the env cards (``{versions}``), one entry per env version: a card lists those of its
#: family's versions (``families.versions_of``), newest first (:func:`versions_card`). The ids of each version differ
#: only in ``families.ENV_VERSIONS``.
VERSION_CARDS: dict[int, str] = {
    2: V2_CARD,
    1: """- v1: the robust filter. ``resample=None`` means ``"soft_liu_west"`` for random particles (v0:
  ``"liu_west"``), and ``particles=None`` means ``"random"`` for the table updates ``learned`` and
  ``frequency`` (v0: ``"calibration"``, the calibration grid's points, fixed): their cloud of 1000 particles
  moves, is resampled like the likelihood's and reads the table by linear interpolation between grid points.
  Nothing else changed (spaces, physics, kwargs; agents of v0 act on v1 unchanged). Why: at
  N = 100 the v0 env's 1000-particle filter, not the policy, decides the strict mean Qloss: multinomial
  resampling now and then drops the mode that holds the truth, and those few runs dominate the mean
  (docs/loss-budget.md). ``MZ-v1``, ``FourArm-v1`` and ``Interferometer-v1`` are the ids to benchmark on.
  Measured on FourArm when v1 was introduced (``scripts/loss_budget.py --env-kwargs '{"resample": ...}'``,
  the agents shipped then, trained on v0, unchanged: the CEM rows are of the CEM agent before its retraining
  on env kwargs alone; N = 100; strict mean Qloss over the bound with its standard error; the
  reference is a 20000-particle Liu-West filter fed the same controls and outcomes; "apart": final env and
  reference estimates more than 0.2 rad apart; the v1 sections of docs/loss-budget.md give these figures for
  the agents shipped now, generated). The cost of the v1 vector step (64 x 1000) against v0's: docs/performance.md.

  | agent, truths (episodes) | v0 env filter | v1 env filter | env / reference, v0 -> v1 | apart, v0 -> v1 |
  |---|---|---|---|---|
  | random, core (3000) | 2.090 +- 0.179 | 1.737 +- 0.032 | 1.206 -> 1.031 | 1.60% -> 0.17% |
  | CEM, core (3000) | 1.451 +- 0.031 | 1.327 +- 0.025 | 1.112 -> 1.021 | 1.33% -> 0.07% |
  | PPO, core (1000) | 1.415 +- 0.052 | 1.404 +- 0.045 | 1.099 -> 1.036 | 1.00% -> 0.10% |
  | Bayes risk, core (1000) | 1.421 +- 0.052 | 1.347 +- 0.044 | 1.121 -> 1.036 | 1.70% -> 0.10% |
  | random, paper (1000) | 7.54 +- 1.85 | 5.72 +- 1.49 | 2.16 -> 1.34 | 4.2% -> 1.1% |
  | CEM, paper (1000) | 5.09 +- 1.42 | 2.43 +- 0.58 | 3.02 -> 0.99 | 2.4% -> 0.9% |

  The paper truths fill the whole box (edges and corners, where twin modes sit just outside it), so even
  the reference errs there; of the CEM runs above 10x the bound, the data favour the truth over the v0
  estimate in 11 of 11 (the filter lost the truth), over the v1 estimate in 4 of 7.

  The learned updates (the shipped CEM agents, trained on v0's grid, unchanged; ``scripts/evaluate.py --agent
  cem --update learned [--device imperfect] --env FourArm-v0|FourArm-v1 [--own-truths S --repetitions 10]``;
  strict mean Qloss over the bound at N = 100 with its standard error): a fixed grid cannot hold a posterior
  narrower than its spacing (pi / 10), the moving cloud can.

  | update, device, truths (episodes) | v0 (calibration grid) | v1 (moving cloud) | v1 likelihood (CEM) |
  |---|---|---|---|
  | learned, ideal, core (3000) | 2.002 +- 0.039 | 1.380 +- 0.026 | 1.324 +- 0.025 |
  | learned, ideal, own truths seed 11 (1000) | 2.046 +- 0.072 | 1.450 +- 0.044 | 1.320 +- 0.044 |
  | learned, ideal, own truths seed 12 (1000) | 2.180 +- 0.072 | 1.396 +- 0.046 | 1.369 +- 0.046 |
  | learned, imperfect chip, core (3000) | 2.315 +- 0.140 | 1.681 +- 0.030 | |
  | learned, imperfect chip, seed 11 (1000) | 2.271 +- 0.075 | 1.747 +- 0.056 | |
  | learned, imperfect chip, seed 12 (1000) | 2.424 +- 0.113 | 1.877 +- 0.155 | |

  The vector step (64 x 1000) of the learned update costs 2.9x v0's (1000 moving particles, each read by
  linear interpolation from 8 table entries, and resampled, against the grid's one read; CPU time, medians of
  15 blocks of 100 steps, both in one process).
""",
    0: """- v0: initial version, the paper's reproduction (frozen bit for bit). Before the first release,
  ``update="surrogate"`` evaluated the network at every particle; on a periodic calibration grid it now
  reads the network's table by default (``update_options={"evaluation": "network"}`` for the network).
  Also before it, inputs that were accepted are refused now, with an error naming them: ``particles="random"``
  with the calibration-grid updates (it was ignored), a number as a one-phase ``true_phase`` and
  ``true_phase=[2 pi]`` on MZ's ``[0, 2 pi)``, and a user model's outputs that are not probabilities (they
  were checked once, at the box centre; now at every call). Valid runs are unchanged.
  On 2026-12-18 (both versions) the networks of ``update="learned"`` and ``"surrogate"`` began to sum in a
  fixed order instead of through BLAS, whose sums changed with the thread count (``OPENBLAS_NUM_THREADS``):
  their tables moved in the last float32 bits, within the tolerance of the recorded rollouts across CPUs,
  and the learned results were regenerated (docs/design.md §4). The likelihood updates are untouched.
  On 2026-12-22 (both versions) the env classes' ``metadata`` became a plain class dict (it was a property, so
  that ``gym.make`` would not wrap ``render_mode="human"``), which Gymnasium before 1.3 requires: ``gym.make`` of
  every id had failed there, RLlib's Gymnasium 1.2 included. ``render_mode="human"`` through ``gym.make`` now
  gets Gymnasium's ``HumanRendering`` window over ``"rgb_array"`` (it needs pygame; it was refused), as for any
  env that renders arrays; the env classes themselves still refuse it. Valid runs are unchanged.
""",
}


#: The ``## Version History`` of a tracking task's card (``families.TRACKING_TASKS``, docs/design.md §18).
TRACKING_VERSION_CARD = """- v0: the first version. The family's physics, spaces and filter at the env version the task
  runs on, a truth that drifts by ``drift`` per probe (the filter following it by ``filter_drift``, the same
  walk by default), and long episodes whose metric is the tracking loss after the burn-in.
"""


def versions_card(versions: tuple[int, ...]) -> str:
    """The ``## Version History`` of a card whose id exists at ``versions``: their entries, newest first."""
    return "".join(VERSION_CARDS[v] for v in sorted(versions, reverse=True))


__all__ = ["DEVICE_BUILDERS", "FAMILIES", "RESAMPLE_CARD", "TRACKING_VERSION_CARD", "UPDATE_BUILDERS", "UPDATE_CARD",
           "VARIANT_DEFAULTS", "VERSION_CARDS", "Family", "Variant", "env_kwargs_taken", "make_variant",
           "named_device", "particles_default", "versions_card"]

#: The defaults of the variant kwargs that are not None, declared once: :func:`make_variant` and the env config
#: (``envs.config.EnvConfig``, which imports this module) read them.
VARIANT_DEFAULTS: dict[str, Any] = {"update": "likelihood", "device": "ideal", "n_particles": 1000, "visibility": 1.0}


def build_ideal_device(family: Family, *, visibility: float) -> Device:
    return IdealDevice(family.ideal_model(visibility))


def build_imperfect_device(family: Family) -> Device:
    """The project's published imperfect chip, ``make_chip(CHIP_SEED, family)``, with its own visibility."""
    if family.name not in FAMILY_SPECS:
        raise ValueError(f"device='imperfect' is the published chip of a shipped family ({sorted(FAMILY_SPECS)}); "
                         f"a {family.name!r} model has none (pass a Device object instead)")
    return make_chip(CHIP_SEED, family=family.name)


#: Named devices: name -> builder(family, *, env kwargs it takes) -> Device (see :func:`make_variant`).
DEVICE_BUILDERS: dict[str, Callable[..., Device]] = {"ideal": build_ideal_device, "imperfect": build_imperfect_device}


def named_device(family: Family, name: str, visibility: float = 1.0) -> Device:
    """The device :data:`DEVICE_BUILDERS` ``[name]`` builds for ``family`` (``visibility`` where it takes one)."""
    check_choice("device", name, DEVICE_BUILDERS)
    builder = DEVICE_BUILDERS[name]
    return builder(family, **({"visibility": visibility} if "visibility" in env_kwargs_taken(builder) else {}))


def resolve_device(family: Family, device: Any, visibility: float) -> tuple[str, Device]:
    """``device`` is a name from :data:`DEVICE_BUILDERS`, a :class:`Device` object, or :class:`CalibrationData`
    (outcomes from its frequencies at the nearest grid point: a :class:`RecordedDevice`)."""
    if isinstance(device, CalibrationData):
        if device.family != family.name:
            raise ValueError(f"calibration data of family {device.family!r} cannot drive a {family.name} env")
        device = RecordedDevice(device)
    if isinstance(device, Device):
        if device.n_phases != family.n_phases or device.n_outcomes != family.n_outcomes:
            raise ValueError(
                f"device {device!r} has {device.n_phases} phases and {device.n_outcomes} outcomes; "
                f"{family.name} needs {family.n_phases} and {family.n_outcomes}"
            )
        return getattr(device, "name", type(device).__name__), device
    return device, named_device(family, device, visibility)


def build_likelihood_update(family: Family, device: Device, options: dict[str, Any], *, visibility: float,
                            particles: str | None, n_particles: int, resample: bool | str) -> Variant:
    """``update="likelihood"``: the ideal model's likelihood (mismatched when the device is not ideal)."""
    if options:
        raise ValueError(f"update='likelihood' takes no update_options, got {sorted(options)}")
    n_particles, fixed, resample = particle_layout(family, particles, n_particles, resample)
    proxy = ModelLikelihood(family.ideal_model(visibility))
    return Variant(family, "likelihood", "", device, proxy, n_particles, fixed, resample)


#: Update variants: name -> builder(family, device, update_options, *, env kwargs it takes) -> Variant.
#: The keyword-only parameters of a builder are the env kwargs it uses (see :func:`make_variant`).
#: Besides the model's likelihood, the learned updates (interferometer_gym.learned): "learned" (the paper's
#: NN posterior), "frequency" (the paper's "approx"), "surrogate" (a smooth network P(d | theta)) and
#: "device" (the device's own likelihood, an oracle reference for simulated devices).
UPDATE_BUILDERS: dict[str, Callable[..., Variant]] = {
    "likelihood": build_likelihood_update,
    "learned": _learned.build_learned_update,
    "frequency": _learned.build_frequency_update,
    "surrogate": _learned.build_surrogate_update,
    "device": _learned.build_device_update,
}


def env_kwargs_taken(builder: Callable[..., Any]) -> list[str]:
    """The env kwargs a device or update builder uses: its keyword-only parameters."""
    return [p.name for p in inspect.signature(builder).parameters.values() if p.kind is p.KEYWORD_ONLY]


def _is_default(value: Any, default: Any) -> bool:
    return value is default or (type(value) is type(default) and value == default)


def particles_default(family: Family, update: str, particles: str | None, version: int) -> str | None:
    """What ``particles=None`` means for ``update`` on ``family`` at env ``version`` (``particles`` itself when it is
    given): the version's ``table_particles`` for the table updates (``learned.builders.TABLE_UPDATES``), its
    ``circle_particles`` (``"grid"`` on v2: the exact posterior) where circular statistics apply
    (``Family.circular``), else None (the update's own layout, ``"random"``)."""
    if particles is not None:
        return particles
    if update in _learned.TABLE_UPDATES:
        return ENV_VERSIONS[version].table_particles
    return ENV_VERSIONS[version].circle_particles if family.circular(version) else None


def make_variant(
    family: Family | str,
    phase_range: str | None = None,
    update: str = VARIANT_DEFAULTS["update"],
    device: Any = VARIANT_DEFAULTS["device"],
    n_particles: int = VARIANT_DEFAULTS["n_particles"],
    particles: str | None = None,
    resample: bool | str | None = None,
    visibility: float = VARIANT_DEFAULTS["visibility"],
    update_options: dict[str, Any] | None = None,
    version: int = 0,
) -> Variant:
    """Build the variant named by the env kwargs (see the env cards for their meaning).

    ``family`` is a :class:`Family` (e.g. :func:`~interferometer_gym.families.custom_family` of a user
    model; ``phase_range`` must then be None) or the name of a shipped family, taken at ``phase_range``
    (None: its default range). The particle kwargs and ``visibility`` go to the update builder and the
    named device builder that take them (:func:`env_kwargs_taken`); one that neither takes must keep its
    default here, else ``ValueError`` names it (e.g. ``n_particles`` for ``update="learned"`` on the calibration
    grid's points): a kwarg is refused, never ignored. ``particles`` defaults to None (the update's own layout:
    ``"random"`` where the update draws particles; for the table updates, ``learned.builders.TABLE_UPDATES``,
    the version's ``table_particles``: ``"calibration"``, the grid's points, on v0, ``"random"`` on v1).
    ``version`` is the env version (:data:`~interferometer_gym.families.ENV_VERSIONS`, not an env kwarg: the
    id's): ``resample=None`` becomes its default (:func:`~interferometer_gym.variant.default_resample`), and where
    its circular statistics apply (``Family.circular``, docs/design.md §16) the variant is ``circular`` and
    ``particles=None`` is the version's ``circle_particles`` (:func:`particles_default`).
    """
    if isinstance(version, bool) or version not in ENV_VERSIONS:
        raise ValueError(f"unknown env version {version!r}; valid: {sorted(ENV_VERSIONS)}")
    if isinstance(family, str):
        family = family_spec(family).at(phase_range)
    elif phase_range is not None:
        raise ValueError(f"phase_range={phase_range!r} applies to a family name, not to a Family object")
    check_choice("update", update, UPDATE_BUILDERS)
    options = check_mapping("update_options", update_options)
    env_kwargs = {"visibility": visibility, "particles": particles, "n_particles": n_particles, "resample": resample}
    builder = UPDATE_BUILDERS[update]
    taken = set(env_kwargs_taken(builder))
    if isinstance(device, str) and device in DEVICE_BUILDERS:
        taken |= set(env_kwargs_taken(DEVICE_BUILDERS[device]))
    if "particles" in taken:
        env_kwargs["particles"] = particles = particles_default(family, update, particles, version)
    if update in _learned.TABLE_UPDATES and particles == CALIBRATION:  # the grid's points: fixed, no resampling
        taken -= {"n_particles", "resample"}
    defaults = inspect.signature(make_variant).parameters
    unused = {name: value for name, value in sorted(env_kwargs.items())
              if name not in taken and not _is_default(value, defaults[name].default)}
    if unused:
        given = ", ".join(f"{name}={value!r}" for name, value in unused.items())
        raise ValueError(f"update={update!r} with device={device!r} does not use the env kwarg(s) {given}: of "
                         f"{sorted(env_kwargs)} it uses only {sorted(taken)}; leave the others unset")
    env_kwargs["visibility"] = check_float("visibility", visibility, 0.0, 1.0)
    if resample is None and "resample" in taken:
        env_kwargs["resample"] = default_resample(env_kwargs["particles"], version)
    device_name, device_obj = resolve_device(family, device, env_kwargs["visibility"])
    variant = builder(family, device_obj, options, **{name: env_kwargs[name] for name in env_kwargs_taken(builder)})
    variant.device_name = device_name
    variant.circular = family.circular(version)
    return variant
