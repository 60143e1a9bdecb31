"""Oracle tests of the Chapter 2 models against closed forms."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fitorobot_nav.core import models as m

P = m.RobotParams()
speeds = st.floats(0.05, 1.4)
slips = st.floats(0.0, 0.3)


def test_straight_line():
    q = m.ckm_step([1.0, 2.0, math.pi / 6], [0.8, 0.8], 2.0, P)
    assert q == pytest.approx([1.0 + 1.6 * math.cos(math.pi / 6), 2.0 + 1.6 * math.sin(math.pi / 6), math.pi / 6])


def test_circle_radius_and_period():
    vr, vl = 0.6, 0.5
    v, w = m.body_velocities(vr, vl, P.b)
    radius, period = v / w, 2 * math.pi / w
    assert radius == pytest.approx(2.75) and period == pytest.approx(10 * math.pi)
    q, dt, pts = np.zeros(3), 0.01, []
    n = int(period / dt)
    for _ in range(n):
        q = m.ckm_step(q, [vr, vl], dt, P)
        pts.append(q[:2])
    q = m.ckm_step(q, [vr, vl], period - n * dt, P)
    pts = np.asarray(pts)
    centre = np.array([0.0, radius])
    assert np.allclose(np.hypot(*(pts - centre).T), radius, atol=1e-9)
    assert np.hypot(*q[:2]) < 1e-6  # back at the start after one period


@given(speeds, speeds, st.floats(-3, 3), st.floats(0.001, 1.0))
def test_ekm_equals_ckm_at_zero_slip(vr, vl, th, dt):
    q0 = np.array([0.3, -0.2, th])
    assert np.allclose(m.ekm_step(q0, [vr, vl], dt, P, (0.0, 0.0)), m.ckm_step(q0, [vr, vl], dt, P))


@given(speeds, speeds, slips, slips)
def test_ekm_slip_scales_track_speeds(vr, vl, ir, il):
    q0 = np.array([0.0, 0.0, 0.4])
    assert np.allclose(m.ekm_step(q0, [vr, vl], 0.3, P, (ir, il)), m.ckm_step(q0, [vr * (1 - ir), vl * (1 - il)], 0.3, P))


def test_tracking_error_frame():
    # reference 1 m ahead of a robot heading +y: e_x = 1, e_y = 0
    e = m.tracking_error([0.0, 1.0, math.pi / 2], [0.0, 0.0, math.pi / 2])
    assert e == pytest.approx([1.0, 0.0, 0.0], abs=1e-12)
    e = m.tracking_error([-1.0, 0.0, 0.0], [0.0, 0.0, math.pi / 2])  # reference to the robot's left
    assert e == pytest.approx([0.0, 1.0, -math.pi / 2], abs=1e-12)


def _jac(f, x, h=1e-6):
    x = np.asarray(x, float)
    cols = []
    for k in range(len(x)):
        d = np.zeros_like(x)
        d[k] = h
        cols.append((f(x + d) - f(x - d)) / (2 * h))
    return np.column_stack(cols)


@given(speeds, speeds, slips, slips)
@settings(max_examples=50)
def test_linearisation_matches_finite_differences(vrf, vlf, ir, il):
    gamma = [vrf, vlf, ir, il]
    a, _ = m.continuous_error_matrices(gamma, P.b)
    ref = [vrf, vlf]
    ja = _jac(lambda e: m.error_derivative(e, ref, ref, (ir, il), P), np.zeros(3))
    assert np.allclose(ja, a, atol=1e-6)
    # the input matrix of (2.12) with respect to the track speeds
    ju = _jac(lambda u: m.error_derivative(np.zeros(3), u, ref, (ir, il), P), np.asarray(ref))
    b12 = np.array([[(-1 + ir) / 2, (-1 + il) / 2], [0, 0], [(-1 + ir) / P.b, (1 - il) / P.b]])
    assert np.allclose(ju, b12, atol=1e-6)


@given(speeds, speeds, slips, slips, st.floats(-2, 2), st.floats(-2, 2))
def test_virtual_inputs_are_exact_at_zero_error_and_invert(vrf, vlf, ir, il, vr, vl):
    gamma = [vrf, vlf, ir, il]
    u = m.virtual_inputs([vr, vl], gamma, P.b)
    f = m.error_derivative(np.zeros(3), [vr, vl], [vrf, vlf], (ir, il), P)
    assert f == pytest.approx([u[0], 0.0, u[1]], abs=1e-9)  # (2.13)-(2.15)
    assert m.tracks_from_virtual(u, gamma, P.b) == pytest.approx([vr, vl], abs=1e-9)  # (2.24)-(2.25)


def test_discrete_model_error_shrinks_with_ts():
    gamma = [0.6, 0.5, 0.1, 0.05]
    e0 = np.array([0.1, -0.05, 0.05])
    u_tracks = np.array([0.7, 0.55])
    u = m.virtual_inputs(u_tracks, gamma, P.b)
    mismatch = []
    for ts in (0.4, 0.2, 0.1, 0.05):
        exact = m.error_step_exact(e0, u_tracks, gamma[:2], gamma[2:], ts, P)
        lin = m.linear_error_step(e0, u, ts, gamma, P.b)
        mismatch.append(np.linalg.norm(exact - lin))
    assert all(b < 0.6 * a for a, b in zip(mismatch, mismatch[1:])), mismatch


@given(st.lists(st.floats(0, 1), min_size=4, max_size=4))
def test_multilinear_weights_reproduce_a_gamma(t):
    box = m.ParameterBox(lo=(0.1, 0.1, 0.0, 0.0), hi=(1.4, 1.4, 0.25, 0.25))
    gamma = np.asarray(box.lo) + np.asarray(t) * (np.asarray(box.hi) - np.asarray(box.lo))
    w = box.multilinear_weights(gamma)
    assert np.all(w >= -1e-15) and w.sum() == pytest.approx(1.0)
    verts = box.vertices()
    a_mix = sum(wj * m.discrete_error_matrices(v, 0.35, P.b)[0] for wj, v in zip(w, verts))
    assert np.allclose(a_mix, m.discrete_error_matrices(gamma, 0.35, P.b)[0], atol=1e-12)
    assert np.allclose(w @ verts, gamma)


@given(speeds, speeds, slips, slips)
def test_nominal_matrix_is_a_gamma_at_the_nominal_slip(vrf, vlf, ir, il):
    # (2.29) is (2.27) with the slips fixed at their nominal values
    a_v = m.nominal_error_matrix([vrf, vlf], [ir, il], 0.35, P.b)
    assert np.allclose(a_v, m.discrete_error_matrices([vrf, vlf, ir, il], 0.35, P.b)[0])


def test_fl_matrix_closed_loop_has_the_books_characteristic_polynomial():
    # (4.2)-(4.3): with u' of (4.1) and kappa1 = kappa3 the closed loop of (2.22) has
    # det(sI - A'_cl) = (s + k1)(s^2 + k1 s + k2 v + omega^2 - vartheta omega).
    # With kappa2 of (4.6) the constant term is alpha^2 + omega vartheta (v - 1): the poles of
    # (4.4) are exact only for vartheta = 0 or v = 1 m/s (kappa2 = beta v + omega vartheta / v
    # would place them exactly); the controller keeps the book's (4.6).
    v, w, vartheta, xi, beta = 0.55, 0.2, 0.03, 0.6, 1.0
    alpha = math.sqrt(w * w + beta * v * v)
    k1, k2 = 2 * xi * alpha, beta * v + w * vartheta
    a = m.fl_continuous_matrix(v, w, vartheta)
    bmat = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    k = np.array([[-k1, 0.0, 0.0], [0.0, -k2, -k1]])
    got = np.poly(a + bmat @ k)
    want = np.polymul([1, k1], [1, k1, k2 * v + w * w - vartheta * w])
    assert np.allclose(got, want, atol=1e-12)
    assert want[-1] == pytest.approx(k1 * (alpha**2 + w * vartheta * (v - 1)))
