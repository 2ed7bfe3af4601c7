"""``MZ-v0`` and ``MZ-v1``: adaptive single-phase estimation with a Mach-Zehnder interferometer."""

from __future__ import annotations

from typing import Any

from gymnasium.vector import AutoresetMode

from ..families import FAMILY_SPECS
from .base import InterferometerEnv, InterferometerVectorEnv, check_kwargs, vector_card
from .engine import MAX_MEMORY_BYTES

__all__ = ["MZEnv", "MZV1Env", "MZV1VectorEnv", "MZVectorEnv"]


class MZEnv(InterferometerEnv):
    """
    ## Description
    Bayesian estimation of one unknown phase ``phi`` of a Mach-Zehnder interferometer from single
    photons (Cimini et al., Fig. 2). Before each probe the agent sets a control phase ``c``; the
    device sees ``theta = phi + c`` and returns outcome ``d`` with ``P(0|theta) = (1 + V cos theta)/2``.
    A particle filter tracks the posterior of ``phi``; the estimate is the posterior mean. On
    ``[0, 2 pi)`` (default) the likelihood is not monotonic and feedback is needed to tell ``phi``
    from ``2 pi - phi``; on ``[0, pi]`` ``c = 0`` is enough. The bound is the shot-noise limit ``1/N``.

    ## Observation Space
    ``Box(float32, (3,))`` in the ``"raw"`` and ``"log"`` layouts, ``(9,)`` in ``"log_clock"``, picked by
    ``observation=``. ``"raw"`` (default):

    | index | observation | min | max |
    |---|---|---|---|
    | 0 | estimate (posterior mean of phi) | box low | box high |
    | 1 | probes used / n_probes | 0 | 1 |
    | 2 | posterior variance of phi | 0 | width^2 / 4 |

    Values are rounded to float32 and kept within these bounds (a float32 rounding over a bound is
    clipped back to it; the float64 posterior itself always satisfies them).

    ``"log"``: the posterior's spread on a scale of order one:

    | index | observation | min | max |
    |---|---|---|---|
    | 0 | estimate (posterior mean of phi) | box low | box high |
    | 1 | probes used / n_probes | 0 | 1 |
    | 2 | log posterior standard deviation of phi | log(1e-6 width) | log(width / 2) |

    A standard deviation below ``LOG_FLOOR = 1e-6`` of the box width (``interferometer_gym.envs.engine``)
    is reported at that floor (clipped, so the log stays finite); a correlation with a phase whose variance is
    exactly 0 is 0. Values are rounded to float32 and kept within these bounds, as in ``"raw"``.

    {clock}

    ## Action Space
    ``Box(-1, 1, (1,), float32)``, mapped affinely onto the control range ``c in [-pi, pi]``
    (action 0 is ``c = 0``). A NaN, infinite, out-of-range or wrongly shaped action raises ``ValueError``;
    one that is not real numbers (bools, complex numbers, strings, None) raises ``TypeError``.

    {actions}

    ## Rewards
    Here ``Tr Cov`` is the posterior variance of phi.

    {rewards}

    ## Starting State
    The truth ``phi`` is drawn uniformly from the box (less ``truth_margin``, 0 by default) with
    ``self.np_random``, or fixed by ``reset(options={"true_phase": [phi]})`` (an array of shape ``(1,)``, as an
    action is; on ``[0, 2 pi)`` a truth of ``2 pi`` is refused). The belief starts from the uniform prior over the
    box.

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
    - ``phase_range`` (``"full"``): ``"full"`` = ``[0, 2 pi)`` (one period: ``2 pi`` is the phase 0 and lies
      outside), ``"half"`` = ``[0, pi]``.
    {update}
    - ``visibility`` (1.0): fringe visibility ``V`` of the ideal device and model.
    - ``n_particles`` (1000), ``particles`` (None: ``"random"``, drawn from the prior, where the update draws
      particles; or ``"grid"``: a fixed grid of cell centres; refused by the updates whose particles are the
      calibration grid).
    {resample}
    - ``update_options``: extra options of the update variant.
    - ``render_mode``: ``None`` or ``"rgb_array"`` (posterior marginal, estimate and truth).
    {size}

    ## Version History
    {versions}
    """

    family_name = "MZ"

    def __init__(self, *, n_probes: int = 100, phase_range: str = FAMILY_SPECS["MZ"].default_range,
                 reward: str = "trace", observation: str = "raw", action: str = "absolute", truth_margin: float = 0.0,
                 update: str = "likelihood", device: Any = "ideal", visibility: float = 1.0, n_particles: int = 1000,
                 particles: str | None = None, resample: bool | str | None = None,
                 update_options: dict[str, Any] | None = None,
                 max_memory_bytes: int = MAX_MEMORY_BYTES,
                 render_mode: str | None = None, **kwargs: Any):
        check_kwargs(type(self), kwargs)
        self._init_single(self._preset_family(phase_range),
                          {"n_probes": n_probes, "reward": reward, "observation": observation, "action": action,
                           "truth_margin": truth_margin, "max_memory_bytes": max_memory_bytes,
                           "render_mode": render_mode},
                          {"update": update, "device": device, "visibility": visibility, "n_particles": n_particles,
                           "particles": particles, "resample": resample, "update_options": update_options})


class MZV1Env(MZEnv):
    __doc__ = MZEnv.__doc__  # one card for every version: its version history says what changed

    version = 1


class MZVectorEnv(InterferometerVectorEnv):
    __doc__ = vector_card(MZEnv)

    family_name = "MZ"

    def __init__(self, num_envs: int = 1, *, n_probes: int = 100,
                 phase_range: str = FAMILY_SPECS["MZ"].default_range, reward: str = "trace",
                 observation: str = "raw", action: str = "absolute", truth_margin: float = 0.0,
                 update: str = "likelihood", device: Any = "ideal", visibility: float = 1.0, n_particles: int = 1000,
                 particles: str | None = None, resample: bool | str | None = None,
                 update_options: dict[str, Any] | None = None,
                 max_memory_bytes: int = MAX_MEMORY_BYTES,
                 render_mode: str | None = None, autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 **kwargs: Any):
        check_kwargs(type(self), kwargs)
        self._init_vector(num_envs, autoreset_mode, self._preset_family(phase_range),
                          {"n_probes": n_probes, "reward": reward, "observation": observation, "action": action,
                           "truth_margin": truth_margin, "max_memory_bytes": max_memory_bytes,
                           "render_mode": render_mode},
                          {"update": update, "device": device, "visibility": visibility, "n_particles": n_particles,
                           "particles": particles, "resample": resample, "update_options": update_options})


class MZV1VectorEnv(MZVectorEnv):
    __doc__ = vector_card(MZV1Env)

    version = 1
