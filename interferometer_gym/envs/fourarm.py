"""``FourArm-v0`` and ``FourArm-v1``: adaptive three-phase estimation with a two-photon four-arm interferometer."""

from __future__ import annotations

from .base import InterferometerEnv, vector_class, versioned_class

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

    {card_end}
    """

    family_name = "FourArm"


FourArmVectorEnv = vector_class(FourArmEnv)
FourArmV1Env = versioned_class(FourArmEnv, 1)
FourArmV1VectorEnv = versioned_class(FourArmVectorEnv, 1)
