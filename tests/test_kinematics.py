"""Kinematics of the 3-PRS against the geometry of the errata, for three different robots."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from prs3_env.robot import kinematics as kin
from prs3_env.robot.kinematics import KinematicsError
from prs3_env.robot.params import RobotParams

DEFAULT = RobotParams.default()
GEOMETRIES = {
    "default": {},
    "wide_base": {"first_leg_angle": 0.0, "base_radius": 0.3, "platform_radius": 0.1,
                  "rod_length": 0.4},
    "near_vertical": {"first_leg_angle": 1.0, "base_radius": 0.22, "platform_radius": 0.18,
                      "rod_length": 0.25},
}
N_POSES = 200
EZ = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Robot:
    name: str
    params: RobotParams
    poses: np.ndarray          # (N_POSES, 3) random task poses inside the workspace
    u: np.ndarray              # radial unit vectors, (leg, xyz), built here from th0
    t: np.ndarray              # tangents (revolute axes)


def _legs(params: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    th = [params.first_leg_angle + i * 2.0 * math.pi / 3.0 for i in range(3)]
    u = np.array([[math.cos(a), math.sin(a), 0.0] for a in th])
    t = np.array([[-math.sin(a), math.cos(a), 0.0] for a in th])
    return u, t


def _random_poses(params: RobotParams, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    z0 = params.home_pose[0]
    out = []
    while len(out) < n:
        pose = np.array([z0 + rng.uniform(-0.45, 0.45) * params.stroke,
                         rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4)])
        if kin.workspace_check(params, pose).inside:
            out.append(pose)
    return np.array(out)


@pytest.fixture(scope="module", params=list(GEOMETRIES), ids=list(GEOMETRIES))
def robot(request) -> Robot:
    params = DEFAULT.replace(**GEOMETRIES[request.param])
    seed = list(GEOMETRIES).index(request.param) + 2012
    u, t = _legs(params)
    return Robot(request.param, params, _random_poses(params, N_POSES, seed), u, t)


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _vee(m: np.ndarray) -> np.ndarray:
    """Axial vector of the skew part of a 3x3 matrix."""
    return 0.5 * np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])


# --- errata checks at random poses --------------------------------------------------------------

def test_leg_frames_follow_first_leg_angle(robot: Robot) -> None:
    u, t = kin.leg_frames(robot.params)
    assert np.max(np.abs(u - robot.u)) < 1e-15
    assert np.max(np.abs(t - robot.t)) < 1e-15
    th = kin.leg_angles(robot.params)
    assert th[0] == robot.params.first_leg_angle
    assert np.allclose(np.diff(th), 2.0 * math.pi / 3.0, atol=1e-15)


def test_rotation_matrix_is_rz_ry_rx() -> None:
    rng = np.random.default_rng(6)
    angles = rng.uniform(-math.pi, math.pi, size=(50, 3))
    worst = 0.0
    for roll, pitch, yaw in angles:
        expected = _rz(yaw) @ _ry(pitch) @ _rx(roll)
        worst = max(worst, np.max(np.abs(kin.rotation_matrix(roll, pitch, yaw) - expected)))
    assert worst < 1e-15
    batch = kin.rotation_matrix(angles[:, 0], angles[:, 1], angles[:, 2])
    assert batch.shape == (50, 3, 3)
    expected = np.array([_rz(c) @ _ry(b) @ _rx(a) for a, b, c in angles])
    assert np.max(np.abs(batch - expected)) < 1e-15


def test_full_pose_rotation_is_rz_ry_rx_with_parasitic_yaw(robot: Robot) -> None:
    fp = kin.full_pose(robot.params, robot.poses)
    assert fp.rotation.shape == (N_POSES, 3, 3)
    worst = 0.0
    for pose, rot, yaw in zip(robot.poses, fp.rotation, fp.yaw, strict=True):
        _, roll, pitch = pose
        expected_yaw = math.atan2(math.sin(pitch) * math.sin(roll),
                                  math.cos(pitch) + math.cos(roll))
        assert abs(yaw - expected_yaw) < 1e-15
        worst = max(worst, np.max(np.abs(rot - _rz(yaw) @ _ry(pitch) @ _rx(roll))))
    assert worst < 1e-15
    assert np.max(np.abs(kin.parasitic_yaw(robot.poses[:, 1], robot.poses[:, 2]) - fp.yaw)) < 1e-15
    assert np.all(fp.position[:, 2] == robot.poses[:, 0])          # heave is the origin height


def test_sphere_centres_lie_in_leg_planes(robot: Robot) -> None:
    spheres = kin.sphere_centres(robot.params, robot.poses)
    assert spheres.shape == (N_POSES, 3, 3)
    plane = np.einsum("nij,ij->ni", spheres, robot.t)              # t_i . P_i
    assert np.max(np.abs(plane)) < 1e-14


def test_rods_have_their_length(robot: Robot) -> None:
    p = robot.params
    spheres = kin.sphere_centres(p, robot.poses)
    q = kin.inverse(p, robot.poses)
    sliders = p.base_radius * robot.u[None] + q[..., None] * EZ    # B_i = g u_i + q_i e_z
    lengths = np.linalg.norm(spheres - sliders, axis=-1)
    assert np.max(np.abs(lengths - p.rod_length)) < 1e-14
    assert np.all(spheres[..., 2] > q)                               # slider below its sphere


def test_sphere_spacing_and_centroid(robot: Robot) -> None:
    p = robot.params
    spheres = kin.sphere_centres(p, robot.poses)
    for i, j in ((0, 1), (0, 2), (1, 2)):
        d = np.linalg.norm(spheres[:, i] - spheres[:, j], axis=-1)
        assert np.max(np.abs(d - math.sqrt(3.0) * p.platform_radius)) < 1e-14
    fp = kin.full_pose(p, robot.poses)
    assert np.max(np.abs(spheres.mean(axis=1) - fp.position)) < 1e-15
    # Sphere i sits at h u_i in the platform frame.
    local = np.einsum("nkj,nik->nij", fp.rotation, spheres - fp.position[:, None])
    assert np.max(np.abs(local - p.platform_radius * robot.u[None])) < 1e-15


def test_parasitic_translation_solves_leg_plane_constraints(robot: Robot) -> None:
    """x, y from least squares on t_i . (p + R h u_i) = 0 (independent of the errata formula)."""
    p = robot.params
    fp = kin.full_pose(p, robot.poses)
    a = robot.t[:, :2]
    worst = 0.0
    for pos, rot in zip(fp.position, fp.rotation, strict=True):
        b = -np.einsum("ij,ij->i", robot.t, p.platform_radius * (rot @ robot.u.T).T)
        xy, *_ = np.linalg.lstsq(a, b, rcond=None)
        assert np.max(np.abs(a @ xy - b)) < 1e-15                  # consistent: yaw is right
        worst = max(worst, np.max(np.abs(xy - pos[:2])))
    assert worst < 1e-15


def test_rod_elevations_place_the_spheres(robot: Robot) -> None:
    p = robot.params
    psi = kin.rod_elevations(p, robot.poses)
    q = kin.inverse(p, robot.poses)
    sliders = p.base_radius * robot.u[None] + q[..., None] * EZ
    rebuilt = sliders + p.rod_length * (-np.cos(psi)[..., None] * robot.u[None]
                                        + np.sin(psi)[..., None] * EZ)
    assert np.max(np.abs(rebuilt - kin.sphere_centres(p, robot.poses))) < 1e-14
    home = kin.rod_elevations(p, p.home_pose)
    assert np.max(np.abs(home - p.home_rod_elevation)) < 1e-15


def test_parasitic_motion_at_twenty_degrees(robot: Robot) -> None:
    """At roll = pitch = 20 deg: about 6 mm of x-y drift per 0.10 m of h, and 3.56 deg of yaw."""
    p = robot.params
    a = math.radians(20.0)
    fp = kin.full_pose(p, (p.home_pose[0], a, a))
    drift = math.hypot(fp.position[0], fp.position[1])
    scale = p.platform_radius / 0.10
    assert 5.0e-3 * scale < drift < 7.0e-3 * scale
    # |(x, y)| = h sqrt(((r22 - r11) / 2)^2 + r21^2) whatever th0 (the formula only rotates).
    rot = _rz(float(fp.yaw)) @ _ry(a) @ _rx(a)
    expected = p.platform_radius * math.hypot(0.5 * (rot[1, 1] - rot[0, 0]), rot[1, 0])
    assert abs(drift - expected) < 1e-15
    assert drift / p.platform_radius == pytest.approx(0.058489, abs=1e-6)
    assert math.degrees(fp.yaw) == pytest.approx(3.56, abs=0.01)
    level = kin.full_pose(p, p.home_pose)
    assert np.max(np.abs(level.position[:2])) == 0.0 and level.yaw == 0.0


# --- inverse and forward ------------------------------------------------------------------------

def test_home_pose_maps_to_mid_stroke(robot: Robot) -> None:
    p = robot.params
    q = kin.inverse(p, p.home_pose)
    assert np.max(np.abs(q - p.home_slider_position)) < 1e-15
    back = kin.forward(p, np.full(3, p.home_slider_position))
    assert np.max(np.abs(back - np.array(p.home_pose))) < 1e-12


def test_forward_inverts_inverse_one_at_a_time(robot: Robot) -> None:
    p = robot.params
    worst = 0.0
    for pose in robot.poses:
        q = kin.inverse(p, pose)
        assert q.shape == (3,)
        back = kin.forward(p, q)
        assert back.shape == (3,)
        worst = max(worst, float(np.max(np.abs(back - pose))))
    assert worst < 1e-9


def test_forward_inverts_inverse_batched(robot: Robot) -> None:
    p = robot.params
    q = kin.inverse(p, robot.poses)
    assert q.shape == (N_POSES, 3)
    sol = kin.forward_solve(p, q)
    assert sol.pose.shape == (N_POSES, 3) and sol.rod_elevation.shape == (N_POSES, 3)
    assert np.max(np.abs(sol.pose - robot.poses)) < 1e-9
    assert sol.residual < 1e-14                                     # m^2
    assert np.max(np.abs(sol.rod_elevation - kin.rod_elevations(p, robot.poses))) < 1e-9
    assert np.max(np.abs(sol.yaw - kin.full_pose(p, robot.poses).yaw)) < 1e-9


def test_batched_and_single_agree(robot: Robot) -> None:
    p = robot.params
    q_batch = kin.inverse(p, robot.poses)
    q_single = np.array([kin.inverse(p, pose) for pose in robot.poses])
    q_list = np.array([kin.inverse(p, tuple(pose)) for pose in robot.poses[:10]])
    assert np.max(np.abs(q_batch - q_single)) < 1e-12
    assert np.max(np.abs(q_list - q_single[:10])) < 1e-15
    x_batch = kin.forward(p, q_batch)
    x_single = np.array([kin.forward(p, q) for q in q_single[:50]])
    assert np.max(np.abs(x_batch[:50] - x_single)) < 1e-12


def test_warm_start_needs_no_more_iterations(robot: Robot) -> None:
    p = robot.params
    rng = np.random.default_rng(7)
    cold_total = warm_total = 0
    for pose in robot.poses[:40]:
        q = kin.inverse(p, pose)
        previous = pose + rng.normal(scale=[1e-3, 1e-3, 1e-3])      # last control period's pose
        cold = kin.forward_solve(p, q)
        warm = kin.forward_solve(p, q, guess=previous)
        assert warm.iterations <= cold.iterations
        assert np.max(np.abs(warm.pose - cold.pose)) < 1e-12
        exact = kin.forward_solve(p, q, guess=pose)
        assert exact.iterations <= 2
        cold_total += cold.iterations
        warm_total += warm.iterations
    assert warm_total < cold_total
    q = kin.inverse(p, robot.poses[:40])
    batch_warm = kin.forward_solve(p, q, guess=robot.poses[:40] + 1e-3)
    assert batch_warm.iterations <= kin.forward_solve(p, q).iterations
    assert np.max(np.abs(batch_warm.pose - robot.poses[:40])) < 1e-9


# --- velocity and acceleration ------------------------------------------------------------------

def _motions(robot: Robot, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    idx = rng.choice(N_POSES, size=n, replace=False)
    pose_d = rng.uniform(-1.0, 1.0, size=(n, 3)) * [0.1, 1.0, 1.0]     # m/s, rad/s
    pose_dd = rng.uniform(-1.0, 1.0, size=(n, 3)) * [1.0, 10.0, 10.0]  # m/s^2, rad/s^2
    return robot.poses[idx], pose_d, pose_dd


def test_jacobian_matches_finite_differences(robot: Robot) -> None:
    p = robot.params
    poses = robot.poses[:30]
    step = 1e-6
    jac = kin.jacobian(p, poses)
    assert jac.shape == (30, 3, 3)
    worst = 0.0
    for pose, j in zip(poses, jac, strict=True):
        fd = np.empty((3, 3))
        for k in range(3):
            dx = np.zeros(3)
            dx[k] = step
            fd[:, k] = (kin.inverse(p, pose + dx, check_stroke=False)
                        - kin.inverse(p, pose - dx, check_stroke=False)) / (2.0 * step)
        worst = max(worst, float(np.max(np.abs(j - fd))))
        assert np.max(np.abs(kin.jacobian(p, pose) - j)) < 1e-14
    assert worst < 1e-7
    # Heave moves every slider one for one.
    assert np.max(np.abs(jac[:, :, 0] - 1.0)) < 1e-12


def test_joint_rates_velocity_and_acceleration(robot: Robot) -> None:
    p = robot.params
    poses, pose_d, pose_dd = _motions(robot, 30, 11)
    dt = 1e-4
    worst_v = worst_a = 0.0
    for x, xd, xdd in zip(poses, pose_d, pose_dd, strict=True):
        qd, qdd = kin.joint_rates(p, x, xd, xdd)
        assert qd.shape == (3,) and qdd.shape == (3,)
        worst_v = max(worst_v, float(np.max(np.abs(qd - kin.jacobian(p, x) @ xd))))

        def q_of(t, x=x, xd=xd, xdd=xdd):
            return kin.inverse(p, x + xd * t + 0.5 * xdd * t * t, check_stroke=False)

        fd = (q_of(dt) - 2.0 * q_of(0.0) + q_of(-dt)) / dt**2
        worst_a = max(worst_a, float(np.linalg.norm(qdd - fd) / np.linalg.norm(qdd)))
        bias = kin.jacobian_dot_times(p, x, xd)
        assert np.max(np.abs(qdd - (kin.jacobian(p, x) @ xdd + bias))) < 1e-10
    assert worst_v < 1e-12
    assert worst_a < 1e-5
    qd_b, qdd_b = kin.joint_rates(p, poses, pose_d, pose_dd)
    assert qd_b.shape == (30, 3)
    assert np.max(np.abs(qd_b - np.einsum("nij,nj->ni", kin.jacobian(p, poses), pose_d))) < 1e-12


def test_task_rates_invert_joint_rates(robot: Robot) -> None:
    p = robot.params
    poses, pose_d, pose_dd = _motions(robot, 30, 12)
    qd, qdd = kin.joint_rates(p, poses, pose_d, pose_dd)
    back_d, back_dd = kin.task_rates(p, poses, qd, qdd)
    assert np.max(np.abs(back_d - pose_d)) < 1e-10
    assert np.max(np.abs(back_dd - pose_dd)) < 1e-10
    for k in range(5):
        one_d, one_dd = kin.task_rates(p, poses[k], qd[k], qdd[k])
        assert one_d.shape == (3,)
        assert np.max(np.abs(one_d - pose_d[k])) < 1e-10
        assert np.max(np.abs(one_dd - pose_dd[k])) < 1e-10
    only_d, zero_dd = kin.task_rates(p, poses, qd)
    assert np.max(np.abs(only_d - pose_d)) < 1e-10 and np.all(zero_dd == 0.0)


def test_platform_motion_matches_finite_differences(robot: Robot) -> None:
    p = robot.params
    poses, pose_d, pose_dd = _motions(robot, 20, 13)
    mot = kin.platform_motion(p, poses, pose_d, pose_dd)
    assert mot.velocity.shape == (20, 3) and mot.angular_velocity.shape == (20, 3)
    dt, dt2 = 1e-6, 1e-4
    worst = {"v": 0.0, "w": 0.0, "yawd": 0.0, "a": 0.0, "alpha": 0.0}
    for k, (x, xd, xdd) in enumerate(zip(poses, pose_d, pose_dd, strict=True)):

        def fp(t, x=x, xd=xd, xdd=xdd):
            return kin.full_pose(p, x + xd * t + 0.5 * xdd * t * t)

        def omega(t, step, fp=fp):
            rd = (fp(t + step).rotation - fp(t - step).rotation) / (2.0 * step)
            return _vee(rd @ fp(t).rotation.T)

        f_plus, f_0, f_minus = fp(dt), fp(0.0), fp(-dt)
        v = (f_plus.position - f_minus.position) / (2.0 * dt)
        worst["v"] = max(worst["v"], float(np.max(np.abs(v - mot.velocity[k]))))
        worst["w"] = max(worst["w"], float(np.max(np.abs(omega(0.0, dt)
                                                          - mot.angular_velocity[k]))))
        yawd = (f_plus.yaw - f_minus.yaw) / (2.0 * dt)
        worst["yawd"] = max(worst["yawd"], abs(float(yawd - mot.yaw_rate[k])))
        a = (fp(dt2).position - 2.0 * f_0.position + fp(-dt2).position) / dt2**2
        worst["a"] = max(worst["a"], float(np.max(np.abs(a - mot.acceleration[k]))))
        alpha = (omega(dt2, 1e-6) - omega(-dt2, 1e-6)) / (2.0 * dt2)
        worst["alpha"] = max(worst["alpha"],
                             float(np.max(np.abs(alpha - mot.angular_acceleration[k]))))
    assert worst["v"] < 1e-6 and worst["w"] < 1e-6 and worst["yawd"] < 1e-6
    assert worst["a"] < 1e-4 and worst["alpha"] < 1e-4
    assert np.max(np.abs(mot.q - kin.inverse(p, poses))) < 1e-15
    assert np.max(np.abs(mot.position - kin.full_pose(p, poses).position)) < 1e-15


# --- errors -------------------------------------------------------------------------------------

def test_errors_are_value_errors() -> None:
    assert issubclass(KinematicsError, ValueError)


@pytest.mark.parametrize(("col", "name"), [(0, "heave"), (1, "roll"), (2, "pitch")])
def test_nan_pose_names_the_coordinate(robot: Robot, col: int, name: str) -> None:
    pose = np.array(robot.params.home_pose)
    pose[col] = np.nan
    for func in (kin.inverse, kin.full_pose, kin.jacobian, kin.rod_elevations):
        with pytest.raises(KinematicsError, match=name):
            func(robot.params, pose)
    batch = robot.poses[:10].copy()
    batch[7, col] = np.inf
    with pytest.raises(KinematicsError) as info:
        kin.inverse(robot.params, batch)
    assert "row 7" in str(info.value) and name in str(info.value)


@pytest.mark.parametrize("shape", [(2,), (4,), (5, 2), (2, 2, 3), ()])
def test_wrong_shape(shape) -> None:
    with pytest.raises(KinematicsError, match="shape"):
        kin.inverse(DEFAULT, np.full(shape, 0.3))
    with pytest.raises(KinematicsError, match="shape"):
        kin.forward(DEFAULT, np.full(shape, 0.175))


def test_unreachable_pose_names_the_leg(robot: Robot) -> None:
    p = robot.params
    pose = np.array([p.home_pose[0], 0.0, 3.0])                      # platform nearly upside down
    w = np.einsum("ij,ij->i", kin.sphere_centres(p, pose), robot.u) - p.base_radius
    legs = np.flatnonzero(np.abs(w) >= p.rod_length)
    assert legs.size > 0                                              # it really is out of reach
    with pytest.raises(KinematicsError) as info:
        kin.inverse(p, pose, check_stroke=False)
    msg = str(info.value)
    assert "out of reach" in msg and f"sphere {legs[0]}" in msg and f"guide {legs[0]}" in msg
    batch = np.vstack([robot.poses[:4], pose])
    with pytest.raises(KinematicsError, match=r"row 4: .*out of reach"):
        kin.inverse(p, batch, check_stroke=False)
    status = kin.workspace_check(p, pose)
    assert not status.inside and "out of reach" in status.violations[0]
    assert np.all(np.isnan(status.q))


def test_heave_above_the_stroke_is_reported_not_clipped(robot: Robot) -> None:
    p = robot.params
    pose = np.array(p.home_pose) + [1.0, 0.0, 0.0]                    # 1 m above home
    with pytest.raises(KinematicsError, match=r"slider 0 at .*stroke"):
        kin.inverse(p, pose)
    q = kin.inverse(p, pose, check_stroke=False)
    assert np.max(np.abs(q - (p.home_slider_position + 1.0))) < 1e-12
    assert np.all(q > p.slider_max)


def _one_slider_out(p: RobotParams, leg: int) -> np.ndarray:
    """A pose with only slider ``leg`` above its stroke, found on a grid of tilts."""
    z0 = p.home_pose[0] + 0.4 * p.stroke
    for roll in np.linspace(-0.3, 0.3, 13):
        for pitch in np.linspace(-0.3, 0.3, 13):
            q = kin.inverse(p, (z0, roll, pitch), check_stroke=False)
            out = np.flatnonzero((q < p.slider_min) | (q > p.slider_max))
            if out.tolist() == [leg]:
                return np.array([z0, roll, pitch])
    raise AssertionError(f"no pose with only slider {leg} out of its stroke")


@pytest.mark.parametrize("leg", [1, 2])
def test_pose_outside_stroke_names_the_slider(robot: Robot, leg: int) -> None:
    p = robot.params
    pose = _one_slider_out(p, leg)
    with pytest.raises(KinematicsError) as info:
        kin.inverse(p, pose)
    msg = str(info.value)
    assert "stroke" in msg and f"slider {leg}" in msg
    q = kin.inverse(p, pose, check_stroke=False)
    assert q[leg] > p.slider_max                                      # returned, not clipped
    assert np.all(np.abs(np.delete(q, leg) - p.home_slider_position) <= p.stroke / 2)
    with pytest.raises(KinematicsError, match=rf"row 3: .*slider {leg}.*stroke"):
        kin.inverse(p, np.vstack([robot.poses[:3], pose]))
    status = kin.workspace_check(p, pose)
    assert not status.inside
    assert any(f"slider {leg}" in v and "stroke" in v for v in status.violations)
    assert status.stroke_margin[leg] == pytest.approx(p.slider_max - q[leg], abs=1e-15)
    assert status.stroke_margin[leg] < 0.0


def test_forward_nan_names_the_slider(robot: Robot) -> None:
    for k in range(3):
        q = np.full(3, robot.params.home_slider_position)
        q[k] = np.nan
        with pytest.raises(KinematicsError, match=rf"q\[{k}\] is not finite"):
            kin.forward(robot.params, q)
    with pytest.raises(KinematicsError, match=r"q\[2\]"):
        kin.forward(robot.params, np.array([[0.1, 0.1, 0.1], [0.1, 0.1, np.nan]]))


@pytest.mark.parametrize("q", [[0.0, 0.0, 1.5], [0.05, 0.30, 0.30], [0.05, 0.60, 0.05]])
def test_forward_unreachable_sliders_raise(robot: Robot, q) -> None:
    # [0, 0, 1.5]: the sphere heights differ by at least 1.5 - 2 l > sqrt(3) h: impossible.
    with pytest.raises(KinematicsError, match="out of reach"):
        kin.forward(robot.params, q)
    with pytest.raises(KinematicsError, match="out of reach"):
        kin.forward(robot.params, np.array([[0.175] * 3, q]))


# --- workspace ----------------------------------------------------------------------------------

def test_home_is_well_inside(robot: Robot) -> None:
    p = robot.params
    status = kin.workspace_check(p, p.home_pose)
    assert status.inside and status.violations == ()
    assert status.conditioning > 0.3
    assert np.max(np.abs(status.stroke_margin - p.stroke / 2.0)) < 1e-15
    assert np.max(np.abs(status.rod_elevation - p.home_rod_elevation)) < 1e-15
    # The level platform's normal is vertical: rod-to-normal angle = pi/2 - elevation.
    assert np.max(np.abs(status.spherical_angle - (math.pi / 2 - p.home_rod_elevation))) < 1e-12


def test_random_poses_have_consistent_margins(robot: Robot) -> None:
    p = robot.params
    for pose in robot.poses[:20]:
        status = kin.workspace_check(p, pose)
        q = kin.inverse(p, pose)
        assert np.max(np.abs(status.q - q)) < 1e-15
        expected = np.minimum(q - p.slider_min, p.slider_max - q)
        assert np.max(np.abs(status.stroke_margin - expected)) < 1e-15
        assert np.all(status.stroke_margin >= 0.0) and 0.05 <= status.conditioning <= 1.0


def test_workspace_extent(robot: Robot) -> None:
    p = robot.params
    ext = kin.workspace_extent(p)
    z0 = p.home_pose[0]
    assert ext.home == pytest.approx(p.home_pose, abs=0.0)
    assert ext.heave[1] - ext.heave[0] == pytest.approx(p.stroke, abs=1e-6)
    assert ext.heave[0] == pytest.approx(z0 - p.stroke / 2, abs=1e-6)
    for low, high in (ext.roll, ext.pitch):
        assert low < 0.0 < high
        assert high - low > math.radians(20.0)                      # tens of degrees of tilt
    for axis, (low, high) in ((1, ext.roll), (2, ext.pitch)):
        inner = np.array(p.home_pose)
        outer = inner.copy()
        inner[axis], outer[axis] = high - 1e-6, high + 1e-6
        assert kin.workspace_check(p, inner).inside
        assert not kin.workspace_check(p, outer).inside
        inner[axis], outer[axis] = low + 1e-6, low - 1e-6
        assert kin.workspace_check(p, inner).inside
        assert not kin.workspace_check(p, outer).inside


# --- the compiled pass over sampled trajectories ---------------------------------------------

def test_the_compiled_trajectory_pass_is_the_vectorised_kinematics(robot: Robot) -> None:
    """Slider motion and workspace membership of random poses, rates and accelerations, inside
    and outside the workspace: the compiled pass gives the vectorised functions' slider motion
    to round-off, calls no pose inside that the workspace evaluation puts outside, and doubts
    only poses within a hair of a limit."""
    from prs3_env.robot.kinematics.trajectory import MARGIN, trajectory_geometry, trajectory_rows

    p = robot.params
    rng = np.random.default_rng(7)
    n = 4000
    pose = np.array(p.home_pose) + rng.uniform(-1.0, 1.0, (n, 3)) * [0.6 * p.stroke, 0.5, 0.5]
    pose_d = rng.normal(size=(n, 3)) * [0.1, 0.5, 0.5]
    pose_dd = rng.normal(size=(n, 3)) * [1.0, 5.0, 5.0]
    q, qd, qdd = (np.empty((n, 3)) for _ in range(3))
    inside = np.empty(n, dtype=bool)
    doubtful = trajectory_rows(trajectory_geometry(p, kin.DEFAULT_MIN_CONDITIONING), pose,
                               pose_d, pose_dd, q, qd, qdd, inside)
    ev = kin.evaluate_workspace(p, pose)
    truth = ev.inside()
    assert 0.1 * n < truth.sum() < 0.9 * n  # both kinds of pose are tried
    assert not np.any(inside & ~truth)
    assert doubtful == np.count_nonzero(~inside)
    # a pose it doubts although the evaluation has it inside is within MARGIN of a limit
    near = truth & ~inside
    margins = np.concatenate([ev.stroke_margin[near], ev.rod_margin[near]], axis=1)
    assert np.all(np.min(margins, axis=1) < 1e3 * MARGIN) or not near.any()
    ok = truth
    np.testing.assert_allclose(q[ok], kin.inverse(p, pose[ok]), rtol=0, atol=1e-14)
    qd_np, qdd_np = kin.joint_rates(p, pose[ok], pose_d[ok], pose_dd[ok])
    np.testing.assert_allclose(qd[ok], qd_np, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(qdd[ok], qdd_np, rtol=1e-12, atol=1e-13)
    # non-finite input is never inside
    pose[0, 1] = np.nan
    trajectory_rows(trajectory_geometry(p, 0.0), pose[:1], pose_d[:1], pose_dd[:1], q[:1],
                    qd[:1], qdd[:1], inside[:1])
    assert not inside[0]
