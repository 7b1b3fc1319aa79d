"""Issue 10 item 11 (numerics): precise errors naming the argument, and no numpy warnings or
numpy error text from the spline core on degenerate input."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import Geodesic, NearlyCubicSpline, SphereNearlyCubicSpline
from fusion._quat import qlog
from fusion._so3 import as_rotation, rotation_from_quat


@pytest.fixture
def spline():
    t = np.linspace(0.0, 10.0, 11)
    return NearlyCubicSpline(t, Rotation.from_rotvec(np.outer(t, [0.0, 0.1, 0.0])))


def test_qlog_of_an_exact_half_turn_computes_only_the_branch_it_uses():
    half_turns = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a RuntimeWarning would fail the test
        log = qlog(half_turns)
    np.testing.assert_allclose(log, [[np.pi, 0, 0], [0, -np.pi, 0], [0, 0, 0]], atol=1e-15)


def test_two_rotations_a_half_turn_apart_give_no_warning():
    x = Rotation.from_rotvec([[0.0, 0.0, 0.0], [np.pi, 0.0, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        geo = Geodesic.fit([0.0, 2.0], x)
    assert abs(geo.omega - np.pi / 2) < 1e-12


@pytest.mark.parametrize("order", [1.0, True, "1", None])
def test_non_integer_order_is_a_type_error(spline, order):
    message = (
        f"Expected `order` to be an int (0, 1 or 2), got {order!r} of type {type(order).__name__}"
    )
    with pytest.raises(TypeError, match=re.escape(message)):
        spline(5, order)


def test_non_integer_order_is_a_type_error_on_the_sphere_too():
    t = np.linspace(0.0, 1.0, 5)
    points = np.column_stack([np.cos(t), np.sin(t), np.zeros_like(t)])
    sphere = SphereNearlyCubicSpline(t, points)
    message = "Expected `order` to be an int (0, 1 or 2), got 1.0 of type float"
    with pytest.raises(TypeError, match=re.escape(message)):
        sphere(0.5, 1.0)


def test_numpy_integer_order_is_accepted(spline):
    np.testing.assert_array_equal(spline(5, np.int64(1)), spline(5, 1))


def test_two_dimensional_rotation_stack_is_refused_by_name():
    rot = Rotation.from_quat(np.tile([0.0, 0.0, 0.0, 1.0], (2, 1, 1)))
    message = (
        "Expected `rotations` to be a 1-D stack of rotations, shape (N,), got a Rotation of "
        "shape (2, 1)"
    )
    with pytest.raises(ValueError, match=re.escape(message)):
        NearlyCubicSpline([0.0, 1.0], rot)
    with pytest.raises(ValueError, match=re.escape(message)):
        Geodesic.fit([0.0, 1.0], rot)


@pytest.mark.parametrize(
    ("rotations", "message"),
    [
        (
            np.zeros((2, 4)),
            "Expected `rotations` to be a Rotation or an (N, 3, 3) array of rotation matrices, "
            "got shape (2, 4)",
        ),
        (
            [[1, 2], [3]],
            "Expected `rotations` to be a Rotation or an (N, 3, 3) array of rotation matrices, "
            "got list: ",
        ),
    ],
)
def test_bad_rotation_containers_name_the_argument(rotations, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        as_rotation(rotations, 2)


@pytest.mark.parametrize(
    ("quat", "message"),
    [
        (
            [[0, 0, 0, 1.0], [0, 0, 0, 0.0]],
            "Expected `quaternions` to be non-zero quaternions, got norm 0 < 1e-06 at index 1",
        ),
        (
            [[0, 0, 0, 1.0], [0, np.nan, 0, 1.0]],
            "Expected `quaternions` to be finite, got [0.0, nan, 0.0, 1.0] at index 1",
        ),
        ([[0, 0, 1.0]], "Expected `quaternions` to have shape (N, 4) or (4,), got (1, 3)"),
    ],
)
def test_zero_norm_quaternions_name_the_argument_and_index(quat, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        rotation_from_quat(quat)


def test_rotation_from_quat_matches_scipy_on_good_input():
    q = np.random.default_rng(0).normal(size=(5, 4))
    np.testing.assert_array_equal(rotation_from_quat(q).as_quat(), Rotation.from_quat(q).as_quat())


IDENTITY = np.tile(np.eye(3), (3, 1, 1))


@pytest.mark.parametrize(
    ("times", "rotations", "message"),
    [
        ([0.0, np.inf, 2.0], IDENTITY, "Expected `times` to be finite, got inf at index 1"),
        ([0.0, 1.0, np.nan], IDENTITY, "Expected `times` to be finite, got nan at index 2"),
        (
            [0.0, 1.0, 1.0],
            IDENTITY,
            "Expected `times` to be strictly increasing, got 1.0 after 1.0 at index 2",
        ),
        (
            [0.0, 1.0, 2.0],
            np.where(np.arange(3)[:, None, None] == 1, np.inf, IDENTITY),
            "Expected `rotations` to be finite, got NaN/inf at index 1",
        ),
        ([[0.0, 1.0, 2.0]], IDENTITY, "Expected `times` to have shape (N,), got (1, 3)"),
    ],
)
def test_degenerate_inputs_get_exact_messages(times, rotations, message):
    for fit in (NearlyCubicSpline, Geodesic.fit):
        with pytest.raises(ValueError, match=re.escape(message)):
            fit(times, rotations)


def test_non_finite_reference_time_is_refused():
    with pytest.raises(ValueError, match=re.escape("Expected `t_ref` to be finite, got nan")):
        Geodesic.fit([0.0, 1.0], IDENTITY[:2], t_ref=np.nan)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -1.0])
def test_non_finite_evaluation_times_are_refused(spline, bad):
    message = f"Expected `times` within the knots [0.0, 10.0], got {bad} at index 1"
    with pytest.raises(ValueError, match=re.escape(message)):
        spline([1.0, bad], 1)
