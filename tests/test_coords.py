"""Warp quaternion/Euler and angular-velocity/Euler-rate functions against NumPy and finite differences."""

import numpy as np
import warp as wp

from pepc_warp.envs import coords


@wp.kernel
def _convert_kernel(
    quat_in: wp.array[wp.quat],
    omega_in: wp.array[wp.vec3],
    # outputs
    rpy_out: wp.array[wp.vec3],
    rates_out: wp.array[wp.vec3],
    omega_back_out: wp.array[wp.vec3],
    quat_back_out: wp.array[wp.quat],
):
    i = wp.tid()
    rpy = coords.quat_to_rpy(quat_in[i])
    rpy_out[i] = rpy
    rates = coords.omega_to_rpy_rates(rpy, omega_in[i])
    rates_out[i] = rates
    omega_back_out[i] = coords.rpy_rates_to_omega(rpy, rates)
    quat_back_out[i] = coords.rpy_to_quat(rpy)


def _run(quat, omega):
    n = len(quat)
    outs = [wp.zeros(n, dtype=t, device="cpu") for t in (wp.vec3, wp.vec3, wp.vec3, wp.quat)]
    wp.launch(
        _convert_kernel,
        dim=n,
        inputs=[wp.array(quat, dtype=wp.quat, device="cpu"), wp.array(omega, dtype=wp.vec3, device="cpu")],
        outputs=outs,
        device="cpu",
    )
    return [o.numpy().astype(np.float64) for o in outs]


def _random_rpy(rng, n):
    return np.stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.4, 1.4, n), rng.uniform(-np.pi, np.pi, n)], 1)


def test_against_numpy_reference():
    rng = np.random.default_rng()
    rpy = _random_rpy(rng, 512)
    quat = coords.rpy_to_quat_np(rpy).astype(np.float32)
    omega = rng.normal(size=(512, 3)).astype(np.float32)
    rpy_w, rates_w, omega_back, quat_back = _run(quat, omega)
    np.testing.assert_allclose(rpy_w, coords.quat_to_rpy_np(quat), atol=2e-5)
    np.testing.assert_allclose(rpy_w, rpy, atol=2e-4)
    ref_rates = coords.omega_to_rpy_rates_np(rpy_w, omega)
    rel = np.linalg.norm(rates_w - ref_rates, axis=1) / (np.linalg.norm(ref_rates, axis=1) + 1e-6)
    assert np.median(rel) < 1e-5 and rel.max() < 1e-3
    np.testing.assert_allclose(omega_back, omega, atol=1e-4)
    same = np.abs(np.sum(quat_back * quat, axis=1))  # q and -q are the same rotation
    np.testing.assert_allclose(same, 1.0, atol=1e-5)


def test_matrix_matches_quaternion():
    rng = np.random.default_rng()
    rpy = _random_rpy(rng, 64)
    q = coords.rpy_to_quat_np(rpy)
    x, y, z, w = q.T
    m_q = np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)
    np.testing.assert_allclose(coords.rpy_to_matrix_np(rpy), m_q, atol=1e-12)


def test_quat_rotate_matches_the_rotation_matrix():
    """One quaternion per vector, and one quaternion against several vectors (broadcast)."""
    rng = np.random.default_rng()
    rpy = _random_rpy(rng, 64)
    q, m = coords.rpy_to_quat_np(rpy), coords.rpy_to_matrix_np(rpy)
    v = rng.normal(size=(64, 3))
    np.testing.assert_allclose(coords.quat_rotate_np(q, v), np.einsum("nij,nj->ni", m, v), atol=1e-12)
    np.testing.assert_allclose(coords.quat_rotate_np(q[0], v), v @ m[0].T, atol=1e-12)


def test_rates_are_finite_differences_of_rpy():
    """Integrate a rotation with a known world angular velocity; FD of its Euler angles = rates."""
    rng = np.random.default_rng()
    dt = 1e-4
    rpy0 = _random_rpy(rng, 1)[0] * np.array([0.5, 0.5, 1.0])
    m = coords.rpy_to_matrix_np(rpy0)
    omega = rng.normal(size=3)
    ang = np.linalg.norm(omega) * dt
    k = omega / np.linalg.norm(omega)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    step = np.eye(3) + np.sin(ang) * kx + (1 - np.cos(ang)) * kx @ kx  # exp(omega dt), world frame
    m1 = step @ m
    m_1 = step.T @ m

    def rpy_of(mat):
        return np.array([np.arctan2(mat[2, 1], mat[2, 2]), -np.arcsin(mat[2, 0]), np.arctan2(mat[1, 0], mat[0, 0])])

    fd = (rpy_of(m1) - rpy_of(m_1)) / (2 * dt)
    rpy_w, rates_w, _, _ = _run(coords.rpy_to_quat_np(rpy0[None]).astype(np.float32), omega[None].astype(np.float32))
    np.testing.assert_allclose(rates_w[0], fd, rtol=1e-3, atol=1e-4)


def test_unwrap_yaw():
    prev = np.array([3.1, -3.1, 10.0])
    raw = np.array([-3.1, 3.1, 10.0 - 4 * np.pi + 0.1])
    out = coords.unwrap_yaw_np(prev, raw)
    np.testing.assert_allclose(out, [2 * np.pi - 3.1, -2 * np.pi + 3.1, 10.1], atol=1e-9)
