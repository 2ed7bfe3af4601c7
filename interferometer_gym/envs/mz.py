"""``MZ-v0``, ``MZ-v1`` and ``MZ-v2``: adaptive single-phase estimation with a Mach-Zehnder interferometer."""

from __future__ import annotations

from .base import InterferometerEnv, vector_class, versioned_class

__all__ = ["MZEnv", "MZV1Env", "MZV1VectorEnv", "MZV2Env", "MZV2VectorEnv", "MZVectorEnv"]


class MZEnv(InterferometerEnv):
    """
    ## Description
    Bayesian estimation of one unknown phase ``phi`` of a Mach-Zehnder interferometer from single
    photons (Cimini et al., Fig. 2). Before each probe the agent sets a control phase ``c``; the
    device sees ``theta = phi + c`` and returns outcome ``d`` with ``P(0|theta) = (1 + V cos theta)/2``.
    A particle filter tracks the posterior of ``phi``; the estimate is the posterior mean. On
    ``[0, 2 pi)`` (default) the likelihood is not monotonic and feedback is needed to tell ``phi``
    from ``2 pi - phi``; on ``[0, pi]`` ``c = 0`` is enough. The bound is the shot-noise limit ``1/N``.

    On ``MZ-v2`` the full range ``[0, 2 pi)`` is what it is, a circle (docs/design.md §16): the estimate is the
    posterior's circular mean ``arg sum_m w_m e^{i phi_m}`` (put into the box), the loss (``qloss``, the log
    rewards that read the truth, the evaluation) the wrapped squared error ``wrap(estimate - phi)^2`` with the
    difference in ``(-pi, pi]``, the spread the posterior's mean squared wrapped distance to its circular mean
    ``E wrap(phi - estimate)^2`` (where ``-v0``/``-v1`` have the variance), and the filter is by default the
    exact posterior, an even grid of ``n_particles`` points (``particles="grid"``: the posterior after ``n``
    probes is a trigonometric polynomial of degree ``n``, so the grid gives its circular mean exactly for
    ``n <= n_particles - 2``); with ``particles="random"`` the Liu-West move wraps around the circle. The
    evaluation reports the Holevo variance of the errors beside the Qloss. On ``[0, pi]`` (no circle) ``MZ-v2``
    is ``MZ-v1``.

    ## Observation Space
    ``Box(float32, (3,))`` in the ``"raw"`` and ``"log"`` layouts, ``(9,)`` in ``"log_clock"``, picked by
    ``observation=``. ``"raw"`` (default):

    | index | observation | min | max |
    |---|---|---|---|
    | 0 | estimate (posterior mean of phi; circular mean on ``MZ-v2``'s circle) | box low | box high |
    | 1 | probes used / n_probes | 0 | 1 |
    | 2 | posterior variance of phi (``MZ-v2``'s circle: ``E wrap(phi - estimate)^2``) | 0 | width^2 / 4 |

    Values are rounded to float32 and kept within these bounds (a float32 rounding over a bound is
    clipped back to it; the float64 posterior itself always satisfies them).

    ``"log"``: the posterior's spread on a scale of order one:

    | index | observation | min | max |
    |---|---|---|---|
    | 0 | estimate (posterior mean of phi; circular mean on ``MZ-v2``'s circle) | box low | box high |
    | 1 | probes used / n_probes | 0 | 1 |
    | 2 | log posterior standard deviation of phi (its root, on the circle) | log(1e-6 width) | log(width / 2) |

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

    {card_end}
    """

    family_name = "MZ"


MZVectorEnv = vector_class(MZEnv)
MZV1Env = versioned_class(MZEnv, 1)
MZV1VectorEnv = versioned_class(MZVectorEnv, 1)
MZV2Env = versioned_class(MZEnv, 2)
MZV2VectorEnv = versioned_class(MZVectorEnv, 2)
