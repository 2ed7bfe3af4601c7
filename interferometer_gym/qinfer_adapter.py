"""QInfer adapter: the paper's reference particle filter on the project's physics (docs/design.md §5.2).

``qinfer`` 1.0 (the last release on PyPI) predates NumPy 2 and SciPy 1.14. Importing this module
imports it with three compatibility fixes, each confined to qinfer's own module objects; the user's
``numpy`` and ``scipy`` modules are left exactly as they were:

1. **``scipy.integrate.cumtrapz``** (removed in SciPy 1.14) is imported by ``qinfer.distributions``.
   The name is provided on ``scipy.integrate`` as an alias of ``cumulative_trapezoid`` only while
   qinfer is being imported, then removed again (qinfer keeps its own reference).
2. **``np.int`` / ``np.float``** (removed in NumPy 1.24) are read by the ``dtype`` properties of
   ``RealDomain``, ``IntegerDomain`` and ``MultinomialDomain``. Those three properties are replaced
   on the qinfer classes by ones returning the builtins ``float`` / ``int``, which is what the old
   aliases were.
3. **``scipy.linalg.sqrtm(cov, disp=False)``** in ``LiuWestResampler`` (``disp`` deprecated in SciPy
   1.16, removed in 1.18). ``qinfer.resamplers`` gets its own ``la`` namespace whose ``sqrtm`` accepts
   ``disp`` and, for ``disp=False``, returns ``(sqrtm(A), error)`` with the error estimate the old
   SciPy returned, ``||S S - A||_F^2 / ||A||_F``.

Warnings about qinfer's optional backends (PyOpenCL, IPython parallel) and its deprecated
``scipy.ndimage.filters`` import are silenced during the import only.

The models :class:`QInferMZModel` and :class:`QInferFourArmModel` evaluate the likelihood with
:mod:`interferometer_gym.physics`, so a :func:`qinfer_updater` on the same particles and outcomes
gives the same posterior as :class:`~interferometer_gym.beliefs.ParticleFilter` (resampling off).
Experiment parameters are a structured array with one field ``c`` holding the ``k`` controls;
:meth:`QInferInterferometerModel.expparams` builds it. Note that qinfer's own random draws (prior
sampling, resampling, simulation) use NumPy's global generator; :func:`qinfer_updater` draws nothing.
"""

from __future__ import annotations

import importlib
import sys
import warnings
from types import ModuleType
from typing import Any

import numpy as np
import scipy.integrate
import scipy.linalg

from .families import Family, family_spec
from .likelihoods import check_model_probabilities
from .physics import FourArmInterferometer, InterferometerModel, MachZehnder, as_settings

__all__ = ["QInferFourArmModel", "QInferInterferometerModel", "QInferMZModel", "import_qinfer", "qinfer",
           "qinfer_updater"]


class _LinalgWithOldSqrtm:
    """``scipy.linalg`` as qinfer's resampler expects it: ``sqrtm`` still accepts ``disp``."""

    def __getattr__(self, name: str):
        return getattr(scipy.linalg, name)

    @staticmethod
    def sqrtm(a: np.ndarray, disp: bool = True):
        if not disp and not np.all(np.isfinite(a)):  # SciPy < 1.14 refuses such input, later ones return NaNs
            return np.full(np.shape(a), np.nan), np.inf
        root = scipy.linalg.sqrtm(a)
        if disp:
            return root
        # The error estimate of SciPy < 1.14 for disp=False (infinite when the root has NaNs).
        if not np.all(np.isfinite(root)):
            return root, np.inf
        return root, np.linalg.norm(root @ root - a, "fro") ** 2 / np.linalg.norm(a, "fro")


def _patch_domain_dtypes(domains: ModuleType) -> None:
    """Fix 2: the domain ``dtype`` properties without the removed ``np.int`` / ``np.float``."""
    domains.RealDomain.dtype = property(lambda self: float, doc="The dtype of one element: ``float``.")
    domains.IntegerDomain.dtype = property(lambda self: int, doc="The dtype of one element: ``int``.")
    domains.MultinomialDomain.dtype = property(
        lambda self: np.dtype([("k", int, self.n_elements)]), doc="The dtype of one element: ``k`` counts."
    )


def import_qinfer() -> ModuleType:
    """Import ``qinfer`` with the three compatibility fixes of the module docstring (idempotent)."""
    if "qinfer" in sys.modules and getattr(sys.modules["qinfer"], "_interferometer_gym_patched", False):
        return sys.modules["qinfer"]
    added_alias = not hasattr(scipy.integrate, "cumtrapz")
    if added_alias:  # fix 1, set only for the import
        scipy.integrate.cumtrapz = scipy.integrate.cumulative_trapezoid
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Could not import", module="qinfer")
            warnings.filterwarnings("ignore", message=".*scipy.ndimage.filters", category=DeprecationWarning)
            module = importlib.import_module("qinfer")
    finally:
        if added_alias:
            del scipy.integrate.cumtrapz
    _patch_domain_dtypes(module.domains)
    module.resamplers.la = _LinalgWithOldSqrtm()  # fix 3, qinfer.resamplers' own name for scipy.linalg
    module._interferometer_gym_patched = True
    return module


qinfer = import_qinfer()


class QInferInterferometerModel(qinfer.FiniteOutcomeModel):
    """A QInfer ``FiniteOutcomeModel`` of one of the project's physical models.

    Model parameters are the unknown phases ``phi`` (``k`` of them), valid inside the estimation
    box of ``family`` (closed box, as for the native filter); experiment parameters hold the controls
    ``c`` (field ``"c"``, ``k`` floats); the likelihood is ``physics_model.probabilities(phi + c)``.
    """

    def __init__(self, physics_model: InterferometerModel, family: Family):
        if physics_model.n_phases != family.n_phases or physics_model.n_outcomes != family.n_outcomes:
            raise ValueError(f"model {physics_model!r} does not match the {family.name} family")
        self.physics_model = physics_model
        self.family = family
        super().__init__()

    @property
    def n_modelparams(self) -> int:
        return self.physics_model.n_phases

    @property
    def modelparam_names(self) -> list[str]:
        k = self.n_modelparams
        return [r"\phi"] if k == 1 else [rf"\phi_{i + 1}" for i in range(k)]

    @property
    def expparams_dtype(self) -> list[tuple]:
        return [("c", float, (self.n_modelparams,))]

    @property
    def is_n_outcomes_constant(self) -> bool:
        return True

    def n_outcomes(self, expparams: np.ndarray | None) -> int:
        return self.physics_model.n_outcomes

    def are_models_valid(self, modelparams: np.ndarray) -> np.ndarray:
        """True for the rows of ``modelparams`` (shape ``(n_models, k)``) inside the estimation box."""
        modelparams = np.asarray(modelparams, dtype=float)
        return np.all((modelparams >= self.family.low) & (modelparams <= self.family.high), axis=-1)

    def expparams(self, controls: np.ndarray) -> np.ndarray:
        """Experiment parameters for controls of shape ``(n_experiments, k)`` (or ``(k,)`` for one)."""
        controls = as_settings(controls, self.n_modelparams, name="controls")
        controls = controls.reshape(-1, self.n_modelparams)
        eps = np.empty(controls.shape[0], dtype=self.expparams_dtype)
        eps["c"] = controls
        return eps

    def likelihood(self, outcomes: np.ndarray, modelparams: np.ndarray, expparams: np.ndarray) -> np.ndarray:
        """``L[i, j, e] = P(outcomes[i] | modelparams[j] + expparams[e]["c"])`` (QInfer's layout)."""
        super().likelihood(outcomes, modelparams, expparams)  # QInfer's call counter
        outcomes = self.physics_model.check_outcomes(np.atleast_1d(outcomes))
        phases = as_settings(modelparams, self.n_modelparams, name="modelparams").reshape(-1, self.n_modelparams)
        controls = np.asarray(expparams["c"], dtype=float).reshape(-1, self.n_modelparams)
        settings = phases[None, :, :] + controls[:, None, :]
        probs = self.physics_model.probabilities(settings)  # (E, M, D)
        if type(self.physics_model) not in (MachZehnder, FourArmInterferometer):  # a user model: checked
            probs = check_model_probabilities(self.physics_model, probs, settings)
        return np.transpose(probs[..., outcomes], (2, 1, 0))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.physics_model!r})"


class QInferMZModel(QInferInterferometerModel):
    """The Mach-Zehnder with visibility ``V`` as a QInfer model; box from ``phase_range`` ("full" | "half")."""

    def __init__(self, visibility: float = 1.0, phase_range: str = "full"):
        super().__init__(MachZehnder(visibility), family_spec(MachZehnder.name).at(phase_range))


class QInferFourArmModel(QInferInterferometerModel):
    """The ideal four-arm interferometer as a QInfer model, box ``[0, pi]^3``."""

    def __init__(self):
        super().__init__(FourArmInterferometer(), family_spec(FourArmInterferometer.name).at())


class _GivenParticles(qinfer.Distribution):
    """A "prior" that hands QInfer fixed particle locations, so the updater starts on them."""

    def __init__(self, particles: np.ndarray):
        self.particles = particles

    @property
    def n_rvs(self) -> int:
        return self.particles.shape[1]

    def sample(self, n: int = 1) -> np.ndarray:
        if n != self.particles.shape[0]:
            raise ValueError(f"these {self.particles.shape[0]} given particles cannot be sampled {n} times")
        return self.particles.copy()


def qinfer_updater(
    model: QInferInterferometerModel,
    particles: np.ndarray,
    weights: np.ndarray | None = None,
    resample: bool = False,
    liu_west_a: float = 0.98,
) -> qinfer.SMCUpdater:
    """A ``qinfer.SMCUpdater`` on the given particles (shape ``(M, k)``) and weights (uniform if None).

    ``resample=False`` sets the resample threshold to 0 (QInfer then never resamples); ``True``
    resamples with Liu-West (``a = liu_west_a``) at ESS < M / 2, as the native filter does. An
    outcome impossible at every particle leaves the weights unchanged (``zero_weight_policy="skip"``),
    the native filter's fallback. With resampling off, ``updater.update(d, model.expparams(c),
    check_for_resample=False)`` also skips QInfer's "small n_ess" warning, which it issues even then.
    """
    particles = as_settings(particles, model.n_modelparams, name="particles")
    if particles.ndim != 2:
        raise ValueError(f"particles must have shape (M, {model.n_modelparams}), got {particles.shape}")
    updater = qinfer.SMCUpdater(
        model,
        particles.shape[0],
        _GivenParticles(particles),
        resampler=qinfer.LiuWestResampler(a=liu_west_a),
        resample_thresh=0.5 if resample else 0.0,
        zero_weight_policy="skip",
    )
    if weights is not None:
        weights = np.asarray(weights, dtype=float)
        if weights.shape != (particles.shape[0],) or np.any(weights < 0) or not np.isfinite(weights).all():
            raise ValueError(f"weights must be {particles.shape[0]} finite non-negative values, "
                             f"got shape {weights.shape}")
        if weights.sum() <= 0:
            raise ValueError("weights must not all be zero")
        updater.particle_weights = weights / weights.sum()
    return updater


class QInferResourceModel(qinfer.FiniteOutcomeModel):
    """A resource model (:mod:`interferometer_gym.resource_families`) as a QInfer model in QInfer's inversion form:
    experiment parameters ``t`` (the multiplier: passes or evolution time) and ``x_`` (the inversion hypothesis), the
    likelihood ``a_d(t) + b_d(t) cos(t (phi - x_))``, i.e. the control phase ``c = -t x_`` (as QInfer's
    ``SimpleInversionModel``). On a circle the distance between model parameters is the wrapped one."""

    def __init__(self, resource_model: Any, low: float, high: float, circular: bool):
        self.resource_model, self.low, self.high, self.circular = resource_model, low, high, circular
        super().__init__()

    @property
    def n_modelparams(self) -> int:
        return 1

    @property
    def expparams_dtype(self) -> list[tuple]:
        return [("t", float), ("x_", float)]

    @property
    def is_n_outcomes_constant(self) -> bool:
        return True

    def n_outcomes(self, expparams: np.ndarray | None) -> int:
        return self.resource_model.n_outcomes

    def are_models_valid(self, modelparams: np.ndarray) -> np.ndarray:
        modelparams = np.asarray(modelparams, dtype=float)
        return np.all((modelparams >= self.low) & (modelparams <= self.high), axis=-1)

    def distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        d = np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))
        if self.circular:
            d = np.minimum(d, 2 * np.pi - np.mod(d, 2 * np.pi))
        return np.sqrt(np.sum(d**2, axis=-1))

    def likelihood(self, outcomes: np.ndarray, modelparams: np.ndarray, expparams: np.ndarray) -> np.ndarray:
        """``L[i, j, e] = P(outcomes[i] | modelparams[j], expparams[e])`` (QInfer's layout)."""
        super().likelihood(outcomes, modelparams, expparams)
        phi = np.asarray(modelparams, dtype=float).reshape(-1)[None, :]
        t = np.asarray(expparams["t"], dtype=float).reshape(-1, 1)
        x_ = np.asarray(expparams["x_"], dtype=float).reshape(-1, 1)
        probs = self.resource_model.probabilities(phi, t, -t * x_)  # (E, M, D)
        return np.transpose(probs[..., np.atleast_1d(outcomes)], (2, 1, 0))


class ResourceUpdater:
    """One row of a resource env's exact posterior as the QInfer updater its heuristics read (``model``,
    ``sample(n)``, ``data_record``), so that ``qinfer.PGH`` and ``qinfer.ExpSparseHeuristic`` run as they are on the
    env's posterior: ``sample`` draws from it with ``rng`` (never NumPy's global state), ``data_record`` has one
    entry per probe of the row's episode."""

    def __init__(self, engine: Any, row: int, rng: np.random.Generator):
        self.engine, self.row, self.rng = engine, row, rng
        self.model = QInferResourceModel(engine.model, engine.low, engine.high, engine.circular)

    def sample(self, n: int = 1) -> np.ndarray:
        return self.engine.posterior.sample(self.row, n, self.rng)[:, None]

    @property
    def data_record(self) -> range:
        return range(int(self.engine.probes_used[self.row]))
