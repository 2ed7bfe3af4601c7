"""Circular statistics (docs/design.md §16): wrapping, the circular mean, the wrapped error, the Holevo variance."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from interferometer_gym.circular import (
    TWO_PI,
    angle,
    circular_mean,
    circular_moment,
    holevo_variance,
    holevo_variance_of_errors,
    into_period,
    wrap,
    wrapped_squared_error,
)

angles = st.floats(-50.0, 50.0, allow_nan=False)


@given(angles)
def test_wrap_lies_in_half_open_interval_and_keeps_the_phase(x):
    y = float(wrap(x))
    assert -np.pi < y <= np.pi
    assert abs(np.exp(1j * y) - np.exp(1j * x)) < 1e-12


def test_wrap_ends():
    assert wrap(np.pi) == np.pi
    assert wrap(-np.pi) == np.pi
    assert wrap(3 * np.pi) == np.pi
    assert wrap(0.0) == 0.0


@given(angles, st.floats(-10.0, 10.0, allow_nan=False))
def test_into_period_lies_in_the_box(x, low):
    y = float(into_period(x, low))
    assert low <= y < low + TWO_PI
    assert abs(np.exp(1j * y) - np.exp(1j * x)) < 1e-11


def test_circular_mean_of_a_peak_across_the_ends_of_the_box():
    phases = np.array([0.01, TWO_PI - 0.01])
    weights = np.array([1.0, 1.0])
    assert abs(wrap(circular_mean(weights, phases))) < 1e-15
    assert abs(np.average(phases, weights=weights) - np.pi) < 1e-15  # the Euclidean mean is the far side


@given(st.lists(angles, min_size=1, max_size=20), st.floats(-20.0, 20.0, allow_nan=False), st.data())
def test_rotating_truth_and_phases_together_leaves_every_loss_unchanged(phases, shift, data):
    phases = np.array(phases)
    weights = np.array(data.draw(st.lists(st.floats(0.1, 10.0), min_size=phases.size, max_size=phases.size)))
    truth = data.draw(angles)
    moment = circular_moment(weights, phases)
    if abs(moment) < 1e-6:  # no well-defined mean direction
        return
    estimate = circular_mean(weights, phases)
    rotated = circular_mean(weights, phases + shift)
    assert abs(wrap(rotated - estimate - shift)) < 1e-8
    assert abs(wrapped_squared_error(estimate, truth) - wrapped_squared_error(rotated, truth + shift)) < 1e-7
    assert abs(holevo_variance(moment) - holevo_variance(circular_moment(weights, phases + shift))) < 1e-6 * (
        1 + holevo_variance(moment))


def test_wrapped_squared_error_is_at_most_pi_squared_and_symmetric():
    assert abs(wrapped_squared_error(0.1, TWO_PI - 0.1) - 0.04) < 1e-14
    assert wrap(0.2) == 0.2
    assert wrapped_squared_error(0.0, np.pi) == np.pi ** 2
    x = np.linspace(-10, 10, 101)
    assert np.all(wrapped_squared_error(x, -x) <= np.pi ** 2)
    assert np.allclose(wrapped_squared_error(x, 0.3), wrapped_squared_error(0.3, x))


def test_holevo_variance_against_the_wrapped_normal_closed_form():
    # a wrapped normal of variance s^2 has |E e^{i phi}| = exp(-s^2 / 2), so V_H = e^{s^2} - 1
    rng = np.random.default_rng(1)
    s = 0.4
    errors = rng.normal(0.0, s, 400_000)
    assert abs(holevo_variance_of_errors(errors, np.zeros_like(errors)) - np.expm1(s**2)) < 3e-3
    assert abs(holevo_variance(np.exp(-s**2 / 2)) - np.expm1(s**2)) < 1e-14
    assert holevo_variance(0.0) == np.inf
    assert holevo_variance(1.0) == 0.0


def _strided_views_with_room_after(n_values: int, seed: int = 0):
    """Complex views like a Fourier posterior's first moment (``coef[:, 1]`` of one row), each followed in memory by a
    free slot, with the values to put in them."""
    buffer = np.zeros(65 + 8, dtype=np.complex128)
    view, after = buffer[:65].reshape(1, 65)[:, 1], buffer[65:]
    rng = np.random.default_rng(seed)
    return view, after, rng.normal(size=(n_values, 2)) @ np.array([1.0, 1j]) * 10.0 ** rng.uniform(-3, 3, n_values)


def test_angle_is_numpys_angle_for_every_shape():
    z = np.random.default_rng(1).normal(size=(3, 4, 2)) @ np.array([1.0, 1j])
    for value in (z, z[:, 1], z.T, z[0, 0], np.complex128(-1.0), np.array(0j), np.arange(3.0)):
        ours = angle(value)
        assert ours.shape == np.shape(value)
        np.testing.assert_allclose(ours, np.angle(value), rtol=0, atol=4e-16)


def test_angle_of_a_strided_view_is_that_of_its_contiguous_copy_wherever_numpys_output_lands():
    """NumPy 1.x on AVX-512 takes libm's ``arctan2`` instead of SVML's when the output lands within the input's stride
    span (seen with the output right after the view below); :func:`angle` computes on contiguous copies, so it gives
    the copies' value, bit for bit, either way (docs/design.md §5.3)."""
    view, after, values = _strided_views_with_room_after(300)
    placed_apart = 0
    for value in values:
        view[0] = value
        copy = view.copy()
        expected = np.arctan2(np.array(copy.imag), np.array(copy.real))
        assert angle(view)[0] == expected[0]
        after[0] = 0.0
        next_to_it = np.arctan2(view.imag, view.real, out=after.real[:1])[0]
        placed_apart += next_to_it != expected[0]
    # on NumPy 2 the placement never matters; where it does, it changes a share of the values by an ulp
    assert placed_apart == 0 or np.lib.NumpyVersion(np.__version__) < "2.0.0"
