"""ENU/FLU <-> NED/FRD conversions: hand-worked cases and round trips."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hpf_controller import frames

DEG = math.pi / 180.0


@pytest.mark.parametrize(
    ("enu", "ned"),
    [
        ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),  # east
        ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0)),  # north
        ((0.0, 0.0, 1.0), (0.0, 0.0, -1.0)),  # up is negative down
        ((3.0, -4.0, 12.0), (-4.0, 3.0, -12.0)),
    ],
)
def test_frames_world_vectors_hand_worked(enu, ned) -> None:
    np.testing.assert_allclose(frames.enu_to_ned(enu), ned)
    np.testing.assert_allclose(frames.ned_to_enu(ned), enu)


def test_frames_body_vectors_hand_worked() -> None:
    # A left turn (positive yaw rate about FLU z up) is a negative yaw rate about FRD z down.
    np.testing.assert_allclose(frames.flu_to_frd([0.1, 0.2, 0.3]), [0.1, -0.2, -0.3])
    np.testing.assert_allclose(frames.frd_to_flu([0.1, -0.2, -0.3]), [0.1, 0.2, 0.3])


@pytest.mark.parametrize(
    ("name", "rpy_enu", "rpy_ned"),
    [
        ("heading east", (0, 0, 0), (0, 0, 90)),
        ("heading north", (0, 0, 90), (0, 0, 0)),
        ("heading west", (0, 0, 180), (0, 0, -90)),
        ("heading south", (0, 0, -90), (0, 0, -180)),
        ("north-east", (0, 0, 45), (0, 0, 45)),
        ("nose up 10 deg heading east", (0, -10, 0), (0, 10, 90)),
        ("right wing down 20 deg heading north", (20, 0, 90), (20, 0, 0)),
        ("banked, climbing, heading north-west", (-30, -5, 135), (-30, 5, -45)),
    ],
)
def test_frames_attitude_hand_worked(name, rpy_enu, rpy_ned) -> None:
    q_enu = frames.quaternion_from_euler(*(a * DEG for a in rpy_enu))
    q_ned = frames.orientation_enu_flu_to_ned_frd(q_enu)
    got = frames.euler_from_quaternion(q_ned) / DEG
    got[2] = frames.wrap_angle(got[2] * DEG) / DEG
    want = np.array(rpy_ned, dtype=float)
    want[2] = frames.wrap_angle(want[2] * DEG) / DEG
    np.testing.assert_allclose(got, want, atol=1e-9, err_msg=name)


def test_frames_attitude_matches_vector_transform() -> None:
    # The body x axis (nose) seen in the world must be the same physical direction in both conventions.
    rng = np.random.default_rng(3)
    q_enu = rng.normal(size=(50, 4))
    q_enu /= np.linalg.norm(q_enu, axis=1, keepdims=True)
    q_ned = frames.orientation_enu_flu_to_ned_frd(q_enu)
    from scipy.spatial.transform import Rotation

    for axis_flu in np.eye(3):
        world_enu = Rotation.from_quat(q_enu).apply(axis_flu)
        world_ned = Rotation.from_quat(q_ned).apply(frames.flu_to_frd(axis_flu))
        np.testing.assert_allclose(frames.enu_to_ned(world_enu), world_ned, atol=1e-12)


def test_frames_heading_helpers() -> None:
    np.testing.assert_allclose(frames.heading_enu_to_ned(0.0), math.pi / 2)
    np.testing.assert_allclose(frames.heading_ned_to_enu(math.pi / 2), 0.0)
    np.testing.assert_allclose(frames.heading_enu_to_ned(math.pi / 2), 0.0)


def test_frames_quaternion_order() -> None:
    q = np.array([0.1, 0.2, 0.3, 0.9])
    q /= np.linalg.norm(q)
    np.testing.assert_allclose(frames.xyzw_to_wxyz(q), [q[3], q[0], q[1], q[2]])
    np.testing.assert_allclose(frames.wxyz_to_xyzw(frames.xyzw_to_wxyz(q)), q)


finite = st.floats(-1e4, 1e4, allow_nan=False)
angles = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.tuples(finite, finite, finite))
def test_frames_vector_round_trip(v) -> None:
    np.testing.assert_allclose(frames.ned_to_enu(frames.enu_to_ned(v)), v)
    np.testing.assert_allclose(frames.frd_to_flu(frames.flu_to_frd(v)), v)


@settings(max_examples=60, deadline=None)
@given(angles, st.floats(-1.5, 1.5), angles)
def test_frames_attitude_round_trip_and_euler_rule(roll, pitch, yaw) -> None:
    q = frames.quaternion_from_euler(roll, pitch, yaw)
    back = frames.orientation_ned_frd_to_enu_flu(frames.orientation_enu_flu_to_ned_frd(q))
    # q and -q are the same rotation (at yaw = -pi the round trip lands on the other one)
    np.testing.assert_allclose(back * np.sign(np.dot(back, q)), q, atol=1e-12)
    r2, p2, y2 = frames.euler_from_quaternion(frames.orientation_enu_flu_to_ned_frd(q))
    assert abs(frames.wrap_angle(r2 - roll)) < 1e-9
    assert abs(p2 + pitch) < 1e-9
    assert abs(frames.wrap_angle(y2 - (math.pi / 2 - yaw))) < 1e-9


def test_frames_vectorised_shapes() -> None:
    q = frames.quaternion_from_euler(np.zeros(5), np.zeros(5), np.linspace(0, 1, 5))
    assert q.shape == (5, 4)
    assert frames.orientation_enu_flu_to_ned_frd(q).shape == (5, 4)
    assert frames.euler_from_quaternion(q).shape == (5, 3)
    assert frames.enu_to_ned(np.zeros((2, 7, 3))).shape == (2, 7, 3)


def test_frames_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="shape"):
        frames.enu_to_ned([1.0, 2.0])
    with pytest.raises(ValueError, match="non-zero"):
        frames.orientation_enu_flu_to_ned_frd([0, 0, 0, 0])
    with pytest.raises(ValueError, match="latitude_deg"):
        frames.LocalTangentPlane(95.0, 0.0)
    with pytest.raises(ValueError, match="longitude_deg"):
        frames.LocalTangentPlane(0.0, float("nan"))


def test_frames_tangent_plane_hand_worked() -> None:
    # At the equator one degree of latitude is M(0) * pi / 180 = 110574.3 m; of longitude N(0) pi/180 = 111319.5 m.
    ltp = frames.LocalTangentPlane(0.0, 0.0, 100.0)
    lla = ltp.enu_to_geodetic([111319.49, 110574.39, 5.0])
    np.testing.assert_allclose(lla, [1.0, 1.0, 105.0], atol=1e-5)
    # At 60 deg a degree of longitude is about half as long as at the equator.
    ltp60 = frames.LocalTangentPlane(60.0, 10.0)
    lon_deg_per_m = ltp60.enu_to_geodetic([1.0, 0.0, 0.0])[1] - 10.0
    assert 1.0 / lon_deg_per_m == pytest.approx(55800.0, rel=2e-3)


@settings(max_examples=40, deadline=None)
@given(st.floats(-80, 80), st.floats(-179, 179), st.tuples(finite, finite, finite))
def test_frames_tangent_plane_round_trip(lat, lon, enu) -> None:
    ltp = frames.LocalTangentPlane(lat, lon, 50.0)
    np.testing.assert_allclose(ltp.geodetic_to_enu(ltp.enu_to_geodetic(enu)), enu, atol=1e-6)


def test_frames_core_imports_without_rclpy() -> None:
    code = (
        "import sys; sys.modules['rclpy'] = None\n"
        "import hpf_controller.frames\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
