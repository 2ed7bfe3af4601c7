"""Exact posteriors of one parameter for the resource families (docs/design.md §17).

Two representations, each exact or provably near it, never a particle cloud that cannot resolve ``2 pi / k``:

- :class:`FourierPosterior`, for a phase on the full circle probed at integer multipliers (``MultiPassMZ``): every
  likelihood ``a + b cos(k phi + c)`` is a trigonometric polynomial of degree ``k``, so from the uniform prior the
  posterior after probes of total multiplier ``D`` is one of degree ``D``. It is kept as its circular moments
  ``c_n = E e^{i n phi}``, ``n = 0..max_degree``, updated exactly by
  ``c_n' = (a c_n + b/2 (e^{ic} c_{n+k} + e^{-ic} c_{n-k})) / Z`` with ``c_{-n} = conj(c_n)`` and the normaliser
  ``Z = a + b Re(e^{ic} c_k)``, the predictive probability of the outcome. Only rounding separates it from the
  posterior; every moment of every harmonic is one number away.
- :class:`GridPosterior`, for a parameter on a box probed at real multipliers (``Ramsey``'s ``omega t``): the
  posterior's weights at the ``N`` cell centres of the box (midpoint rule), dense enough to resolve the fastest
  fringe the probes can make (docs/design.md §17 gives the rule and the check against a finer grid).

Both are batched over ``B`` rows (one episode each) and updated by one compiled call per step. With drift
(docs/design.md §18) each row is then diffused by its own Gaussian step: :meth:`FourierPosterior.diffuse` exactly (a
wrapped Gaussian multiplies ``c_n`` by ``exp(-n^2 s^2 / 2)``: the posterior keeps its degree),
:meth:`GridPosterior.diffuse` by the walk's cell-to-cell kernel (:func:`~.drift.grid_kernel`), reflected at the box's
edges.
"""

from __future__ import annotations

import numba
import numpy as np

from .circular import TWO_PI, angle, into_period
from .drift import diffuse_rows

__all__ = ["FourierPosterior", "GridPosterior"]


@numba.njit(cache=True)
def _fourier_update(coef, degree, rows, multipliers, controls, a, b, scratch, evidence):  # pragma: no cover
    """One Bayes update of the rows ``rows``: ``coef[b, n] = E e^{i n phi}`` (``n = 0..max``) times the likelihood
    ``a[b] + b[b] cos(k phi + c)``, renormalised; ``degree[b]`` grows by ``k`` (capped at the array's end, where every
    coefficient of a posterior from at most that many passes is zero). ``evidence[b]`` is the normaliser."""
    top = coef.shape[1] - 1
    for i in range(rows.shape[0]):
        row = rows[i]
        k = multipliers[row]
        phase = np.exp(1j * controls[row])
        half_b = 0.5 * b[row]
        z = a[row] + b[row] * (phase * coef[row, k]).real if k <= top else a[row]
        evidence[row] = z
        new_degree = min(degree[row] + k, top)
        for n in range(new_degree + 1):
            up = coef[row, n + k] if n + k <= top else 0.0j
            m = n - k
            down = coef[row, m] if m >= 0 else np.conj(coef[row, -m])
            scratch[n] = (a[row] * coef[row, n] + half_b * (phase * up + np.conj(phase) * down)) / z
        scratch[0] = 1.0  # exactly: the normaliser divides it out
        for n in range(new_degree + 1):
            coef[row, n] = scratch[n]
        degree[row] = new_degree


#: Below this a moment's diffusion factor ``exp(-n^2 s^2 / 2)`` is taken as 0 (with every higher one): the moments
#: are at most 1 in modulus, so this changes none by more than it, and no subnormal number is ever formed.
NEGLIGIBLE_FACTOR = 1e-300


#: The diffusion's recurrence restarts from exponentials every this many moments (bounding its rounding to about
#: ``(BLOCK / 4)^2`` ulps, ``1e-12``).
BLOCK = 256


@numba.njit(cache=True)
def _fourier_diffuse(parts, degree, rows, stds):  # pragma: no cover
    """``c_n *= exp(-n^2 s^2 / 2)`` for ``n = 1..degree[row]`` (``s = stds[i]`` of ``rows[i]``; ``parts`` is the
    moments' float64 view, ``c_n`` at ``2n, 2n + 1``), the characteristic function of a wrapped Gaussian step.

    The factor ``f_n = q^(n^2)``, ``q = exp(-s^2 / 2)``, comes from a recurrence on four interleaved chains, ``f_(n+4)
    = f_n r_n`` with ``r_n = q^(8 n + 16)``, ``r_(n+4) = r_n q^32``, so that the multiplications do not wait on one
    another; each block of :data:`BLOCK` moments starts from two exponentials (``q^(a^2)``, ``q^a``)."""
    for i in range(rows.shape[0]):
        row = rows[i]
        h = 0.5 * stds[i] * stds[i]
        top = degree[row]
        q = np.exp(-h)
        q2 = q * q
        q8 = q2 * q2 * q2 * q2
        q16 = q8 * q8
        turn = q16 * q16
        for start in range(1, top + 1, BLOCK):
            f1 = np.exp(-h * start * start)
            if f1 < NEGLIGIBLE_FACTOR:  # and every later one
                for m in range(2 * start, 2 * top + 2):
                    parts[row, m] = 0.0
                break
            qa = np.exp(-h * start)
            step = qa * qa * q  # f_(a+1) / f_a = q^(2a + 1), then times q^2 for each next one
            f2 = f1 * step
            f3 = f2 * step * q2
            f4 = f3 * step * q2 * q2
            qa8 = qa * qa
            qa8 = qa8 * qa8
            qa8 = qa8 * qa8
            r1 = qa8 * q16
            r2, r3, r4 = r1 * q8, r1 * q8 * q8, r1 * q8 * q8 * q8
            stop = min(start + BLOCK, top + 1)
            n = start
            while n + 3 < stop:
                parts[row, 2 * n] *= f1
                parts[row, 2 * n + 1] *= f1
                parts[row, 2 * n + 2] *= f2
                parts[row, 2 * n + 3] *= f2
                parts[row, 2 * n + 4] *= f3
                parts[row, 2 * n + 5] *= f3
                parts[row, 2 * n + 6] *= f4
                parts[row, 2 * n + 7] *= f4
                f1, f2, f3, f4 = f1 * r1, f2 * r2, f3 * r3, f4 * r4
                r1, r2, r3, r4 = r1 * turn, r2 * turn, r3 * turn, r4 * turn
                n += 4
            for m in range(n, stop):  # the block's last few
                factor = np.exp(-h * m * m)
                parts[row, 2 * m] *= factor
                parts[row, 2 * m + 1] *= factor


@numba.njit(cache=True)
def _grid_update(weights, points, rows, multipliers, controls, a, b, evidence):  # pragma: no cover
    """One Bayes update of the grid weights of ``rows`` by ``a + b cos(r x + c)``, renormalised to sum 1;
    ``evidence[b]`` is the predictive probability ``sum_j w_j L_j``. A zero normaliser keeps the weights. The
    equally spaced points let a phasor turn by ``e^{i r h}`` from point to point instead of a cosine per point."""
    n = weights.shape[1]
    for i in range(rows.shape[0]):
        row = rows[i]
        r, ar, br = multipliers[row], a[row], b[row]
        z = np.exp(1j * (r * points[0] + controls[row]))
        turn = np.exp(1j * r * (points[1] - points[0])) if n > 1 else 1.0 + 0.0j
        total = 0.0
        for j in range(n):
            v = weights[row, j] * (ar + br * z.real)
            weights[row, j] = v
            total += v
            z *= turn
        evidence[row] = total
        if total > 0.0:
            scale = 1.0 / total
            for j in range(n):
                weights[row, j] *= scale


@numba.njit(cache=True)
def _grid_mean_variance(weights, points, rows, mean, variance):  # pragma: no cover
    """The mean and variance (two passes) of the grid posterior of each row of ``rows``."""
    for i in range(rows.shape[0]):
        row = rows[i]
        m = 0.0
        for j in range(weights.shape[1]):
            m += weights[row, j] * points[j]
        v = 0.0
        for j in range(weights.shape[1]):
            d = points[j] - m
            v += weights[row, j] * d * d
        mean[row], variance[row] = m, v


#: The moments' sums skip the ends of the grid where every weight is below this: together they weigh less than
#: ``n_grid x 1e-20``, under the rounding of the sums.
NEGLIGIBLE_WEIGHT = 1e-20


#: The multipliers whose phasors :func:`_grid_moments` turns together: a compile-time trip count, with every lane's
#: state at a fixed offset in one array, lets the compiler prove the lanes independent and use vector registers (on
#: AVX-512, 16 did and 8 or 12 did not); a ladder of at most :data:`~.envs.resource_engine.LADDER_LENGTH` is one pass.
MOMENT_LANES = 16


@numba.njit(cache=True)
def _grid_moments(weights, points, multipliers, mean, moments):  # pragma: no cover
    """Per row: ``E e^{i r (x - mean)}`` for each ``r`` of ``multipliers`` (a phasor turned point to point), over
    the span of points whose weight is not negligible (:data:`NEGLIGIBLE_WEIGHT`).

    :data:`MOMENT_LANES` multipliers' phasors turn in the same pass over the points, in real and imaginary parts side
    by side (unused lanes turn a zero phasor): each is the same complex arithmetic in the same order as one multiplier
    at a time (``w z``, ``z e^{i r h}``), so only the speed differs."""
    n, count, lanes = weights.shape[1], multipliers.shape[0], MOMENT_LANES
    # z (real, imaginary), the sum (real, imaginary), the turn e^{i r h} (real, imaginary): lanes each
    state = np.zeros(6 * lanes)
    for row in range(weights.shape[0]):
        lo, hi = 0, n - 1
        while lo < hi and weights[row, lo] < NEGLIGIBLE_WEIGHT:
            lo += 1
        while hi > lo and weights[row, hi] < NEGLIGIBLE_WEIGHT:
            hi -= 1
        for start in range(0, count, lanes):
            for q in range(lanes):
                z, turn = 0.0j, 1.0 + 0.0j
                if start + q < count:
                    r = multipliers[start + q]
                    z = np.exp(1j * r * (points[lo] - mean[row]))
                    turn = np.exp(1j * r * (points[1] - points[0])) if n > 1 else turn
                state[q], state[lanes + q], state[2 * lanes + q], state[3 * lanes + q] = z.real, z.imag, 0.0, 0.0
                state[4 * lanes + q], state[5 * lanes + q] = turn.real, turn.imag
            for j in range(lo, hi + 1):
                w = weights[row, j]
                for q in range(lanes):
                    re, im = state[q], state[lanes + q]
                    state[2 * lanes + q] += w * re
                    state[3 * lanes + q] += w * im
                    state[q] = re * state[4 * lanes + q] - im * state[5 * lanes + q]
                    state[lanes + q] = re * state[5 * lanes + q] + im * state[4 * lanes + q]
            for q in range(min(lanes, count - start)):
                moments[row, start + q] = complex(state[2 * lanes + q], state[3 * lanes + q])


@numba.njit(cache=True)
def _expected_sharpness(coef, multipliers, phases, a, b, out):  # pragma: no cover
    """``out[i, j] = E_d |E[e^{i phi} | d]|`` after the probe ``(multipliers[i], phases[j])``: with the numerator
    ``N_d = a_d c_1 + b_d / 2 (e^{ic} c_{1+k} + e^{-ic} c_{1-k})`` of the updated first moment, ``sum_d |N_d|`` (the
    predictive probability ``Z_d`` cancels)."""
    top = coef.shape[0] - 1
    c1 = coef[1]
    turns = np.exp(1j * phases)
    for i in range(multipliers.shape[0]):
        k = multipliers[i]
        up = coef[k + 1] if k + 1 <= top else 0.0j
        down = np.conj(coef[k - 1])
        for j in range(phases.shape[0]):
            e = turns[j]
            wave = e * up + np.conj(e) * down
            total = 0.0
            for d in range(a.shape[1]):
                total += abs(a[i, d] * c1 + 0.5 * b[i, d] * wave)
            out[i, j] = total


@numba.njit(cache=True)
def _expected_variance(weights, points, multipliers, phases, a, b, out):  # pragma: no cover
    """``out[i, j] = E_d Var(x | d)`` after the probe ``(multipliers[i], phases[j])`` of a grid posterior: from the
    sums ``S_p = sum_j w_j x_j^p (a_d + b_d cos(r x_j + c))``, ``sum_d (S_2 - S_1^2 / S_0)``."""
    n = weights.shape[0]
    m0 = 0.0
    m1 = 0.0
    m2 = 0.0
    for q in range(n):
        m0 += weights[q]
        m1 += weights[q] * points[q]
        m2 += weights[q] * points[q] * points[q]
    for i in range(multipliers.shape[0]):
        f0 = 0.0j
        f1 = 0.0j
        f2 = 0.0j
        z = np.exp(1j * multipliers[i] * points[0])
        turn = np.exp(1j * multipliers[i] * (points[1] - points[0])) if n > 1 else 1.0 + 0.0j
        for q in range(n):
            wz = weights[q] * z
            f0 += wz
            f1 += wz * points[q]
            f2 += wz * points[q] * points[q]
            z *= turn
        for j in range(phases.shape[0]):
            e = np.exp(1j * phases[j])
            g0, g1, g2 = (e * f0).real, (e * f1).real, (e * f2).real
            total = 0.0
            for d in range(a.shape[1]):
                s0 = a[i, d] * m0 + b[i, d] * g0
                if s0 > 0.0:
                    s1 = a[i, d] * m1 + b[i, d] * g1
                    s2 = a[i, d] * m2 + b[i, d] * g2
                    total += s2 - s1 * s1 / s0
            out[i, j] = total


@numba.njit(cache=True)
def _entropy(p):  # pragma: no cover
    """``-sum_d p_d log p_d`` (``0 log 0 = 0``)."""
    total = 0.0
    for d in range(p.shape[0]):
        if p[d] > 0.0:
            total -= p[d] * np.log(p[d])
    return total


@numba.njit(cache=True)
def _information(i, first, moments, count, phases, a, b, h, out):  # pragma: no cover
    """``out[i, j]``, the mutual information of the probe ``i`` at ``phases[j]`` given its moments
    ``moments[m] = E e^{i m r x}`` (``m = 0..count``): ``H(a + b Re(e^{ic} E e^{i r x})) - E h(r x + c)`` with
    ``E h(r x + c) = h_0 + 2 sum_m h_m Re(e^{imc} moments[m])``."""
    p = np.empty(a.shape[1])
    for j in range(phases.shape[0]):
        e = np.exp(1j * phases[j])
        fringe = (e * first).real
        for d in range(a.shape[1]):
            p[d] = a[i, d] + b[i, d] * fringe
        conditional = h[i, 0]
        turn = e
        for m in range(1, count + 1):
            conditional += 2.0 * h[i, m] * (turn * moments[m]).real
            turn *= e
        out[i, j] = _entropy(p) - conditional


@numba.njit(cache=True)
def _fourier_information(coef, degree, multipliers, phases, a, b, h, counts, out):  # pragma: no cover
    """:func:`_information` of each candidate ``(multipliers[i], phases[j])`` of a Fourier posterior of degree
    ``degree``: the moments of ``k phi`` are ``c_{mk}``, zero beyond the degree, so the sum is exact up to
    ``min(counts[i], degree // k)``."""
    top = coef.shape[0] - 1
    moments = np.zeros(top + 1, dtype=np.complex128)
    for i in range(multipliers.shape[0]):
        k = multipliers[i]
        count = min(counts[i], degree // k, top // k)
        for m in range(count + 1):
            moments[m] = coef[m * k]
        first = coef[k] if k <= top else 0.0j
        _information(i, first, moments, count, phases, a, b, h, out)


@numba.njit(cache=True)
def _grid_information(weights, points, multipliers, phases, a, b, h, counts, out):  # pragma: no cover
    """:func:`_information` of each candidate of a grid posterior: the moments ``E e^{i m r x}``, ``m = 0..counts[i]``,
    over the span of points whose weight is not negligible (:data:`NEGLIGIBLE_WEIGHT`). Each harmonic turns every
    point's phasor once more (the points independent of one another, summed in two interleaved halves)."""
    n = weights.shape[0]
    lo, hi = 0, n - 1
    while lo < hi and weights[lo] < NEGLIGIBLE_WEIGHT:
        lo += 1
    while hi > lo and weights[hi] < NEGLIGIBLE_WEIGHT:
        hi -= 1
    span = hi - lo + 1
    moments = np.zeros(h.shape[1], dtype=np.complex128)
    turns = np.empty(span, dtype=np.complex128)
    powers = np.empty(span, dtype=np.complex128)
    total = 0.0
    for q in range(span):
        total += weights[lo + q]
    for i in range(multipliers.shape[0]):
        count = counts[i]
        z = np.exp(1j * multipliers[i] * points[lo])
        step = np.exp(1j * multipliers[i] * (points[1] - points[0])) if n > 1 else 1.0 + 0.0j
        for q in range(span):
            turns[q] = z
            powers[q] = weights[lo + q]
            z *= step
        moments[0] = total
        for m in range(1, count + 1):
            even = 0.0j
            odd = 0.0j
            for q in range(0, span - 1, 2):
                powers[q] *= turns[q]
                powers[q + 1] *= turns[q + 1]
                even += powers[q]
                odd += powers[q + 1]
            if span % 2:
                powers[span - 1] *= turns[span - 1]
                even += powers[span - 1]
            moments[m] = even + odd
        _information(i, moments[1] if count >= 1 else 0.0j, moments, count, phases, a, b, h, out)


class FourierPosterior:
    """The exact posterior of a phase on ``[low, low + 2 pi)`` from a uniform prior, as its circular moments
    ``coef[b, n] = E e^{i n phi}`` for ``n = 0..max_degree`` (see the module docstring)."""

    circular = True

    def __init__(self, n_rows: int, max_degree: int, low: float = 0.0):
        self.low = float(low)
        self.coef = np.zeros((n_rows, max_degree + 1), dtype=np.complex128)
        self.degree = np.zeros(n_rows, dtype=np.int64)
        self.evidence = np.ones(n_rows)
        self._scratch = np.zeros(max_degree + 1, dtype=np.complex128)

    def reset(self, rows: np.ndarray) -> None:
        """The uniform prior in ``rows``: ``c_0 = 1``, every other moment 0 (of a prior on ``[low, low + 2 pi)``,
        ``E e^{i n phi}`` is 0 for every ``n != 0``)."""
        self.coef[rows] = 0.0
        self.coef[rows, 0] = 1.0
        self.degree[rows] = 0
        self.evidence[rows] = 1.0

    def update(self, rows: np.ndarray, multipliers: np.ndarray, controls: np.ndarray, a: np.ndarray,
               b: np.ndarray) -> None:
        """Multiply the posterior of ``rows`` by ``a + b cos(k phi + c)`` (per row) and renormalise; the
        multipliers are integers ``>= 0``."""
        _fourier_update(self.coef, self.degree, rows, multipliers, controls, a, b, self._scratch, self.evidence)

    def diffuse(self, rows: np.ndarray, stds: np.ndarray) -> None:
        """Diffuse the posterior of each row ``rows[i]`` by a Gaussian step of standard deviation ``stds[i]`` on the
        circle (exactly: ``c_n *= exp(-n^2 s^2 / 2)``, the degree unchanged)."""
        _fourier_diffuse(self.coef.view(np.float64), self.degree, np.asarray(rows, dtype=np.int64),
                         np.ascontiguousarray(stds, dtype=np.float64))

    def predictive(self, multipliers: np.ndarray, controls: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``P(d | data) = a + b Re(e^{ic} c_k)`` of every row for likelihood coefficients ``a``, ``b`` of shape
        ``(B, n_outcomes)``: the probability of each outcome of the probe ``(k, c)`` before it is sent."""
        k = np.minimum(multipliers, self.coef.shape[1] - 1)
        ck = np.where(multipliers < self.coef.shape[1], self.coef[np.arange(k.size), k], 0.0)
        return a + b * (np.exp(1j * controls) * ck).real[:, None]

    def moment(self, harmonic: int) -> np.ndarray:
        """``E e^{i m phi}`` of every row (0 beyond the stored degree, as it is exactly)."""
        if harmonic >= self.coef.shape[1]:
            return np.zeros(self.coef.shape[0], dtype=np.complex128)
        return self.coef[:, harmonic].copy()

    def expected_sharpness(self, row: int, multipliers: np.ndarray, phases: np.ndarray, a: np.ndarray,
                           b: np.ndarray) -> np.ndarray:
        """``E_d |E e^{i phi}|`` after each candidate probe ``(multipliers[i], phases[j])`` of ``row`` (the likelihood
        coefficients ``a``, ``b`` of shape ``(R, n_outcomes)``): the Bayes risk of the circular variance
        ``1 - |E e^{i phi}|`` is one minus it. Shape ``(R, C)``; multipliers are integers in ``1..max_degree``."""
        out = np.empty((multipliers.size, phases.size))
        _expected_sharpness(self.coef[row], multipliers, phases, a, b, out)
        return out

    def expected_information(self, row: int, multipliers: np.ndarray, phases: np.ndarray, a: np.ndarray,
                             b: np.ndarray, h: np.ndarray, counts: np.ndarray) -> np.ndarray:
        """The mutual information between the outcome and the phase of each candidate probe ``(multipliers[i],
        phases[j])`` of ``row``, shape ``(R, C)``: ``h[i, m]`` are the cosine coefficients of the outcome's entropy
        ``-sum_d p_d log p_d`` as a function of ``theta = k phi + c`` (``p_d = a_d + b_d cos theta``), used up to
        ``counts[i]``; the posterior's degree ends the sum, so it is exact when ``counts`` reach it."""
        out = np.empty((multipliers.size, phases.size))
        _fourier_information(self.coef[row], int(self.degree[row]), multipliers, phases, a, b, h, counts, out)
        return out

    def estimate(self) -> np.ndarray:
        """The circular mean ``arg E e^{i phi}`` of every row, in ``[low, low + 2 pi)``."""
        return into_period(angle(self.coef[:, 1]) if self.coef.shape[1] > 1 else np.zeros(len(self.coef)),
                           self.low)

    def spread(self) -> np.ndarray:
        """The posterior's Holevo variance ``|E e^{i phi}|^-2 - 1`` (``inf`` while the first moment is 0)."""
        r2 = np.abs(self.coef[:, 1]) ** 2
        with np.errstate(divide="ignore"):
            return np.where(r2 > 0, 1.0 / np.where(r2 > 0, r2, 1.0) - 1.0, np.inf)

    def density(self, row: int, n_points: int) -> tuple[np.ndarray, np.ndarray]:
        """The posterior density of ``row`` at ``n_points`` equally spaced phases from ``low`` (by an inverse FFT of
        its moments: ``p(phi) = (1 / 2 pi) sum_n c_n e^{-i n phi}``); ``n_points`` must exceed twice the degree for
        the values to be exact. Returns ``(phases, density)``."""
        degree = int(self.degree[row])
        if n_points <= 2 * degree:
            raise ValueError(f"n_points={n_points} must exceed twice the posterior's degree {degree}")
        spectrum = np.zeros(n_points, dtype=np.complex128)
        spectrum[:degree + 1] = self.coef[row, :degree + 1]
        if degree:
            spectrum[-degree:] = np.conj(self.coef[row, degree:0:-1])
        phases = TWO_PI * np.arange(n_points) / n_points
        # sum_n c_n e^{-i n phi_j}: the forward FFT of the spectrum
        values = np.fft.fft(spectrum).real / TWO_PI
        # phases relative to 0; moments are of phi itself, so the density is at phi = phases (mod 2 pi)
        return into_period(phases, self.low), np.maximum(values, 0.0)

    def sample(self, row: int, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` phases drawn from the posterior of ``row`` (its density on a grid of four times its degree, at least
        1024 points, then uniformly within the chosen cell)."""
        n_points = max(1024, 4 * int(self.degree[row]) + 4)
        phases, density = self.density(row, n_points)
        cells = rng.choice(n_points, size=n, p=density / density.sum())
        return into_period(phases[cells] + (rng.random(n) - 0.5) * TWO_PI / n_points, self.low)


class GridPosterior:
    """A posterior on the box ``[low, high]`` as its weights at ``n_points`` cell centres (midpoint rule), from a
    uniform prior."""

    circular = False

    def __init__(self, n_rows: int, n_points: int, low: float, high: float):
        self.low, self.high = float(low), float(high)
        self.points = low + (np.arange(n_points) + 0.5) * ((high - low) / n_points)
        self.weights = np.full((n_rows, n_points), 1.0 / n_points)
        self.evidence = np.ones(n_rows)
        self._mean, self._variance = np.zeros(n_rows), np.zeros(n_rows)
        # the rows whose weights changed since their mean and variance were computed: a step's update and diffusion
        # are followed by one computation, when they are read
        self._stale = np.ones(n_rows, dtype=bool)
        self._scratch = np.zeros(n_points)

    @property
    def mean(self) -> np.ndarray:
        """Each row's posterior mean (recomputed, where the weights changed, when read)."""
        self._refresh()
        return self._mean

    @property
    def variance(self) -> np.ndarray:
        """Each row's posterior variance (recomputed, where the weights changed, when read)."""
        self._refresh()
        return self._variance

    def _refresh(self) -> None:
        if self._stale.any():
            _grid_mean_variance(self.weights, self.points, np.flatnonzero(self._stale), self._mean, self._variance)
            self._stale[:] = False

    def reset(self, rows: np.ndarray) -> None:
        self.weights[rows] = 1.0 / self.weights.shape[1]
        self.evidence[rows] = 1.0
        self._stale[rows] = True

    def update(self, rows: np.ndarray, multipliers: np.ndarray, controls: np.ndarray, a: np.ndarray,
               b: np.ndarray) -> None:
        """Multiply the posterior of ``rows`` by ``a + b cos(r x + c)`` (per row) and renormalise."""
        _grid_update(self.weights, self.points, rows, multipliers, controls, a, b, self.evidence)
        self._stale[rows] = True

    def diffuse(self, rows: np.ndarray, stds: np.ndarray) -> None:
        """Diffuse the posterior of each row ``rows[i]`` by a Gaussian step of standard deviation ``stds[i]``: the
        walk's cell-to-cell kernel (:func:`~.drift.grid_kernel`), reflected at the box's edges, each row's built and
        applied in one compiled call (:func:`~.drift.diffuse_rows`)."""
        rows = np.asarray(rows, dtype=np.int64)
        diffuse_rows(self.weights, rows, np.ascontiguousarray(stds, dtype=np.float64),
                     (self.high - self.low) / self.weights.shape[1], False, self._scratch)
        self._stale[rows] = True

    def predictive(self, multipliers: np.ndarray, controls: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``P(d | data)`` of every row for the probe ``(r, c)`` (likelihood coefficients ``(B, n_outcomes)``)."""
        fringe = np.einsum("bj,bj->b", self.weights, np.cos(multipliers[:, None] * self.points + controls[:, None]))
        return a + b * fringe[:, None]

    def expected_variance(self, row: int, multipliers: np.ndarray, phases: np.ndarray, a: np.ndarray,
                          b: np.ndarray) -> np.ndarray:
        """``E_d Var(x | d)`` after each candidate probe ``(multipliers[i], phases[j])`` of ``row``: the Bayes risk
        of the squared error. Shape ``(R, C)``."""
        out = np.empty((multipliers.size, phases.size))
        _expected_variance(self.weights[row], self.points, multipliers, phases, a, b, out)
        return out

    def expected_information(self, row: int, multipliers: np.ndarray, phases: np.ndarray, a: np.ndarray,
                             b: np.ndarray, h: np.ndarray, counts: np.ndarray) -> np.ndarray:
        """As :meth:`FourierPosterior.expected_information`, the entropy's series cut at ``counts[i]`` harmonics
        (its tail is the error); shape ``(R, C)``."""
        out = np.empty((multipliers.size, phases.size))
        _grid_information(self.weights[row], self.points, multipliers, phases, a, b, h, counts, out)
        return out

    def moments(self, multipliers: np.ndarray) -> np.ndarray:
        """``E e^{i r (x - mean)}`` of every row for each ``r`` of ``multipliers``, shape ``(B, R)``."""
        moments = np.empty((self.weights.shape[0], multipliers.size), dtype=np.complex128)
        _grid_moments(self.weights, self.points, np.ascontiguousarray(multipliers, dtype=np.float64), self.mean,
                      moments)
        return moments

    def sample(self, row: int, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` values drawn from the posterior of ``row`` (a cell by its weight, then uniformly within it)."""
        w = self.weights[row]
        cells = rng.choice(w.size, size=n, p=w / w.sum())
        width = (self.high - self.low) / w.size
        return self.points[cells] + (rng.random(n) - 0.5) * width
