"""``FourArm-v0`` and ``FourArm-v1``: adaptive three-phase estimation with a two-photon four-arm interferometer."""

from __future__ import annotations

from typing import Any

from gymnasium.vector import AutoresetMode

from .base import InterferometerEnv, InterferometerVectorEnv, check_kwargs, vector_card
from .engine import MAX_MEMORY_BYTES

__all__ = ["FourArmEnv", "FourArmV1Env", "FourArmV1VectorEnv", "FourArmVectorEnv"]


class FourArmEnv(InterferometerEnv):
    """
    ## Description
    Simultaneous Bayesian estimation of three phases ``phi = (phi1, phi2, phi3)`` of a four-arm
    interferometer (two cascaded balanced 4x4 splitters) seeded with two indistinguishable photons
    in modes 2 and 3 (Cimini et al., Figs. 3-6). Before each probe the agent sets control phases
    ``c in [-pi, 0]^3``; the device sees ``theta = phi + c`` and returns one of ten outcomes, the
    unordered pair of output modes ``(k, l)``, ``k <= l``, in lexicographic order. A particle filter
    tracks the posterior over the box ``(0, pi]^3``; the estimate is the posterior mean. The
    quantum Cramér-Rao bound is ``sum_i Var(phi_i) >= 2.5 / N``; random controls reach about
    ``4.13 / N`` at best, a good policy approaches ``2.5 / N``. Two exact symmetries shape the
    posteriors: ``P(d | theta) = P(d | theta + (pi, 0, pi))`` (a twin just outside the box for truths
    near its corners) and ``P(d | theta) = P(d | -theta)`` (for a control ``c`` the truth ``phi`` has the
    twin ``-phi - 2c``, so a policy that holds ``theta`` close to a fixed point keeps a nearby twin).

    ## Observation Space
    ``Box(float32, (10,))`` in the ``"raw"`` and ``"log"`` layouts, ``(16,)`` in ``"log_clock"``, picked by
    ``observation=``. ``"raw"`` (default):

    | index | observation | min | max |
    |---|---|---|---|
    | 0-2 | estimate (posterior mean of phi1, phi2, phi3) | 0 | pi |
    | 3 | probes used / n_probes | 0 | 1 |
    | 4, 7, 9 | posterior variances Cov[1,1], Cov[2,2], Cov[3,3] | 0 | pi^2 / 4 |
    | 5, 6, 8 | posterior covariances Cov[1,2], Cov[1,3], Cov[2,3] | -pi^2 / 4 | pi^2 / 4 |

    (indices 4-9 are the upper triangle of the covariance, row by row). Values are rounded to float32
    and kept within these bounds (a float32 rounding over a bound is clipped back to it).

    ``"log"``: the same estimate and probe fraction, and the covariance on a scale of order one (each
    variance starts at ``pi^2 / 12`` and shrinks by orders of magnitude over an episode):

    | index | observation | min | max |
    |---|---|---|---|
    | 0-2 | estimate (posterior mean of phi1, phi2, phi3) | 0 | pi |
    | 3 | probes used / n_probes | 0 | 1 |
    | 4-6 | log posterior standard deviations log sd(phi1), log sd(phi2), log sd(phi3) | log(1e-6 pi) | log(pi / 2) |
    | 7, 8, 9 | posterior correlations Corr[1,2], Corr[1,3], Corr[2,3] | -1 | 1 |

    A standard deviation below ``LOG_FLOOR = 1e-6`` of the box width (``interferometer_gym.envs.engine``)
    is reported at that floor (clipped, so the log stays finite); a correlation with a phase whose variance is
    exactly 0 is 0. Values are rounded to float32 and kept within these bounds, as in ``"raw"``.

    {clock}

    ## Action Space
    ``Box(-1, 1, (3,), float32)``, mapped affinely onto ``c in [-pi, 0]^3`` (action -1 is ``c = -pi``,
    action +1 is ``c = 0``). A NaN, infinite, out-of-range or wrongly shaped action raises ``ValueError``;
    one that is not real numbers (bools, complex numbers, strings, None) raises ``TypeError``.

    {actions}

    ## Rewards
    {rewards}

    ## Starting State
    The truth is drawn uniformly from the box (less ``truth_margin``, 0 by default) with ``self.np_random``, or
    fixed by ``reset(options={"true_phase": [phi1, phi2, phi3]})``. The belief starts from the uniform prior
    over the box.

    ## Episode End
    ``terminated`` after ``n_probes`` outcomes; ``truncated`` is always False.

    ## Info
    {info}

    ## Arguments
    Every kwarg is checked, never coerced (``True`` is not 1, ``"no"`` is not False): a wrong type raises
    ``TypeError``, a wrong value ``ValueError``, each naming the kwarg.

    - ``n_probes`` (100): probes per episode.
    {truth_margin}
    - ``reward`` (``"trace"``): ``"trace"``, ``"log_trace"``, ``"log_qloss"`` or ``"log_posterior_mse"``
      (see Rewards; ``"log_trace"`` is recommended for training).
    - ``observation`` (``"raw"``): ``"raw"``, ``"log"`` or ``"log_clock"`` (see Observation Space; ``"log"``
      or ``"log_clock"`` is recommended for training).
    - ``action`` (``"absolute"``): ``"absolute"`` or ``"relative"`` (see Action Space; ``"relative"`` is
      recommended for training).
    {update}
    - ``n_particles`` (1000), ``particles`` (None: ``"random"``, drawn from the prior, where the update draws
      particles; or ``"grid"``: a fixed grid of cell centres, ``n_particles`` a cube; refused by the updates whose
      particles are the calibration grid).
    {resample}
    - ``update_options``: extra options of the update variant.
    - ``render_mode``: ``None`` or ``"rgb_array"`` (posterior marginals, estimate and truth).
    {size}

    ## Version History
    {versions}
    """

    family_name = "FourArm"

    def __init__(self, *, n_probes: int = 100, reward: str = "trace", observation: str = "raw",
                 action: str = "absolute", truth_margin: float = 0.0,
                 update: str = "likelihood", device: Any = "ideal", n_particles: int = 1000,
                 particles: str | None = None, resample: bool | str | None = None,
                 update_options: dict[str, Any] | None = None, max_memory_bytes: int = MAX_MEMORY_BYTES,
                 render_mode: str | None = None, **kwargs: Any):
        check_kwargs(type(self), kwargs)
        self._init_single(self._preset_family(),
                          {"n_probes": n_probes, "reward": reward, "observation": observation, "action": action,
                           "truth_margin": truth_margin, "max_memory_bytes": max_memory_bytes,
                           "render_mode": render_mode},
                          {"update": update, "device": device, "n_particles": n_particles,
                           "particles": particles, "resample": resample, "update_options": update_options})


class FourArmV1Env(FourArmEnv):
    __doc__ = FourArmEnv.__doc__  # one card for every version: its version history says what changed

    version = 1


class FourArmVectorEnv(InterferometerVectorEnv):
    __doc__ = vector_card(FourArmEnv)

    family_name = "FourArm"

    def __init__(self, num_envs: int = 1, *, n_probes: int = 100, reward: str = "trace", observation: str = "raw",
                 action: str = "absolute", truth_margin: float = 0.0,
                 update: str = "likelihood", device: Any = "ideal", n_particles: int = 1000,
                 particles: str | None = None, resample: bool | str | None = None,
                 update_options: dict[str, Any] | None = None, max_memory_bytes: int = MAX_MEMORY_BYTES,
                 render_mode: str | None = None,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP, **kwargs: Any):
        check_kwargs(type(self), kwargs)
        self._init_vector(num_envs, autoreset_mode, self._preset_family(),
                          {"n_probes": n_probes, "reward": reward, "observation": observation, "action": action,
                           "truth_margin": truth_margin, "max_memory_bytes": max_memory_bytes,
                           "render_mode": render_mode},
                          {"update": update, "device": device, "n_particles": n_particles,
                           "particles": particles, "resample": resample, "update_options": update_options})


class FourArmV1VectorEnv(FourArmVectorEnv):
    __doc__ = vector_card(FourArmV1Env)

    version = 1
