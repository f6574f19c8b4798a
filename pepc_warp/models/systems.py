"""Small mechanical systems with known dynamics, simulated with NumPy, for testing the models.

Each integrates with semi-implicit Euler at the model step ``dt`` by default, which is exactly the
paper's discrete update (eq. 3): ``qdot' = qdot + qddot dt``, ``q' = q + qdot' dt``. A Lagrangian
model with the right M, V, H therefore reproduces the transitions exactly. The keyword-only fields
``substeps`` and ``integrator`` (as :class:`~pepc_warp.models.lagrangian.LagrangianConfig`'s)
integrate more finely inside ``dt``: with many substeps the transitions follow the continuous-time
motion.

* :class:`PolarArm`: a revolute-prismatic (polar) arm in a vertical plane: a rod of inertia
  ``I0`` about the pivot, carrying a point mass ``m`` at radius ``r`` along it. ``q = (theta, r)``,
  ``M = diag(I0 + m r^2, m)`` (configuration-dependent but diagonal, so both mass structures are
  well specified), ``V = m g r sin(theta)``, viscous joint friction ``H = -b qdot``.
* :class:`TwoLinkArm`: the classic planar 2-link arm with a coupled (non-diagonal) mass matrix.
* :class:`CartPendulum`: a pendulum driven at its pivot on a free, unactuated cart, ``q = (x,
  theta)``: underactuated like the Go1's floating base, with ``M_xx`` the total mass.
"""

from __future__ import annotations

from dataclasses import KW_ONLY, dataclass

import numpy as np

from pepc_warp.models.integration import check_integration, integrate


def _uniform_box(rng: np.random.Generator, n: int, lo, hi, spread: float) -> np.ndarray:
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * spread
    return rng.uniform(mid - half, mid + half, size=(n, lo.size))


@dataclass(frozen=True)
class _Integrated:
    """The integration fields and ``step`` of the systems below, keyword-only."""

    _: KW_ONLY
    substeps: int = 1
    """Integration steps inside ``dt``, the torque held."""
    integrator: str = "euler"
    """``"euler"`` (semi-implicit) or ``"midpoint"`` (:mod:`pepc_warp.models.integration`)."""

    def __post_init__(self) -> None:
        check_integration(self.integrator, self.substeps)

    def step(self, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``z_next`` after ``dt`` under the torques ``u``, by ``substeps`` steps of ``integrator``."""
        q, qdot = z[..., : self.nq], z[..., self.nq :]
        q_next, qdot_next = integrate(
            lambda q_k, qdot_k: self.accel(q_k, qdot_k, u), q, qdot, self.dt, self.substeps, self.integrator
        )
        return np.concatenate([q_next, qdot_next], -1)


@dataclass(frozen=True)
class PolarArm(_Integrated):
    """Revolute-prismatic arm; see the module docstring. Angles from the horizontal."""

    inertia: float = 0.3
    """Rod inertia about the pivot [kg m^2]."""
    mass: float = 1.0
    """Point mass on the prismatic joint [kg]."""
    gravity: float = 9.81
    damping: tuple[float, float] = (0.2, 0.5)
    """Viscous friction of the two joints."""
    dt: float = 0.02
    nq: int = 2
    nu: int = 2

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        r = q[..., 1]
        m = np.zeros((*q.shape[:-1], 2, 2))
        m[..., 0, 0] = self.inertia + self.mass * r * r
        m[..., 1, 1] = self.mass
        return m

    def coriolis(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """``c = C(q, qdot) qdot``."""
        r, th_d, r_d = q[..., 1], qdot[..., 0], qdot[..., 1]
        return np.stack([2.0 * self.mass * r * r_d * th_d, -self.mass * r * th_d * th_d], -1)

    def gravity_force(self, q: np.ndarray) -> np.ndarray:
        th, r = q[..., 0], q[..., 1]
        mg = self.mass * self.gravity
        return np.stack([mg * r * np.cos(th), mg * np.sin(th)], -1)

    def external_force(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        return -np.asarray(self.damping) * qdot

    def actuation(self, u: np.ndarray) -> np.ndarray:
        """``B u``: every joint is driven (``B = I``)."""
        return u

    def accel(self, q: np.ndarray, qdot: np.ndarray, u: np.ndarray) -> np.ndarray:
        rhs = self.actuation(u) + self.external_force(q, qdot) - self.coriolis(q, qdot) - self.gravity_force(q)
        return np.linalg.solve(self.mass_matrix(q), rhs[..., None])[..., 0]

    def inverse(self, q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray) -> np.ndarray:
        """Exact ``tau = M qddot + c + G - H``."""
        mq = np.einsum("...ij,...j->...i", self.mass_matrix(q), qddot)
        return mq + self.coriolis(q, qdot) + self.gravity_force(q) - self.external_force(q, qdot)

    def sample_states(self, rng: np.random.Generator, n: int, spread: float = 1.0) -> np.ndarray:
        """Uniform initial states; ``spread`` scales the box about its centre."""
        return _uniform_box(rng, n, [-np.pi, 0.5, -2.0, -1.0], [np.pi, 1.5, 2.0, 1.0], spread)

    def sample_torques(self, rng: np.random.Generator, z: np.ndarray) -> np.ndarray:
        """Random torques around gravity compensation."""
        return self.gravity_force(z[..., : self.nq]) + rng.uniform(-6.0, 6.0, size=(*z.shape[:-1], self.nu))


@dataclass(frozen=True)
class TwoLinkArm(_Integrated):
    """Planar 2-link arm in a vertical plane (angles from the horizontal, relative elbow)."""

    m1: float = 1.0
    m2: float = 1.0
    l1: float = 0.5
    lc1: float = 0.25
    lc2: float = 0.25
    i1: float = 0.02
    i2: float = 0.02
    gravity: float = 9.81
    damping: tuple[float, float] = (0.1, 0.1)
    dt: float = 0.02
    nq: int = 2
    nu: int = 2

    def _abd(self):
        a = self.i1 + self.i2 + self.m1 * self.lc1**2 + self.m2 * (self.l1**2 + self.lc2**2)
        return a, self.m2 * self.l1 * self.lc2, self.i2 + self.m2 * self.lc2**2

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        a, b, d = self._abd()
        c2 = np.cos(q[..., 1])
        m = np.empty((*q.shape[:-1], 2, 2))
        m[..., 0, 0] = a + 2 * b * c2
        m[..., 0, 1] = m[..., 1, 0] = d + b * c2
        m[..., 1, 1] = d
        return m

    def coriolis(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        _, b, _ = self._abd()
        s2, d1, d2 = np.sin(q[..., 1]), qdot[..., 0], qdot[..., 1]
        return np.stack([-b * s2 * (2 * d1 * d2 + d2 * d2), b * s2 * d1 * d1], -1)

    def gravity_force(self, q: np.ndarray) -> np.ndarray:
        g = self.gravity
        c1, c12 = np.cos(q[..., 0]), np.cos(q[..., 0] + q[..., 1])
        g2 = self.m2 * self.lc2 * g * c12
        return np.stack([(self.m1 * self.lc1 + self.m2 * self.l1) * g * c1 + g2, g2], -1)

    external_force = PolarArm.external_force
    actuation = PolarArm.actuation
    accel = PolarArm.accel
    inverse = PolarArm.inverse

    def sample_states(self, rng: np.random.Generator, n: int, spread: float = 1.0) -> np.ndarray:
        return _uniform_box(rng, n, [-np.pi, -2.5, -2.0, -2.0], [np.pi, 2.5, 2.0, 2.0], spread)

    def sample_torques(self, rng: np.random.Generator, z: np.ndarray) -> np.ndarray:
        return self.gravity_force(z[..., : self.nq]) + rng.uniform(-2.0, 2.0, size=(*z.shape[:-1], self.nu))


@dataclass(frozen=True)
class CartPendulum(_Integrated):
    """A pendulum (mass ``mass`` at ``length``, inertia ``inertia`` about its centre of mass) on a cart
    that slides freely on a horizontal rail. Only the pivot is driven (``u`` acts on theta, the angle
    from hanging down); the cart moves by the reaction, as the Go1's base does. ``M = [[m_c + m,
    m l cos theta], [m l cos theta, m l^2 + I]]``, so ``M_xx`` is the total mass."""

    cart_mass: float = 1.0
    """m_c [kg]."""
    mass: float = 0.5
    """m, the pendulum's mass [kg]."""
    length: float = 0.5
    """l, pivot to the pendulum's centre of mass [m]."""
    inertia: float = 0.01
    """I, the pendulum's inertia about its centre of mass [kg m^2]."""
    gravity: float = 9.81
    damping: tuple[float, float] = (0.1, 0.05)
    """Viscous friction of the rail and the pivot."""
    dt: float = 0.02
    nq: int = 2
    nu: int = 1

    @property
    def total_mass(self) -> float:
        return self.cart_mass + self.mass

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        ml_cos = self.mass * self.length * np.cos(q[..., 1])
        m = np.empty((*q.shape[:-1], 2, 2))
        m[..., 0, 0] = self.total_mass
        m[..., 0, 1] = m[..., 1, 0] = ml_cos
        m[..., 1, 1] = self.mass * self.length**2 + self.inertia
        return m

    def coriolis(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """``c = C(q, qdot) qdot = (-m l sin(theta) thetadot^2, 0)``."""
        c0 = -self.mass * self.length * np.sin(q[..., 1]) * qdot[..., 1] ** 2
        return np.stack([c0, np.zeros_like(c0)], -1)

    def gravity_force(self, q: np.ndarray) -> np.ndarray:
        g1 = self.mass * self.gravity * self.length * np.sin(q[..., 1])
        return np.stack([np.zeros_like(g1), g1], -1)

    external_force = PolarArm.external_force
    accel = PolarArm.accel
    inverse = PolarArm.inverse

    def actuation(self, u: np.ndarray) -> np.ndarray:
        """``B u``: the pivot torque on theta, nothing on the cart."""
        return np.concatenate([np.zeros_like(u), u], -1)

    def sample_states(self, rng: np.random.Generator, n: int, spread: float = 1.0) -> np.ndarray:
        return _uniform_box(rng, n, [-1.0, -np.pi, -1.0, -3.0], [1.0, np.pi, 1.0, 3.0], spread)

    def sample_torques(self, rng: np.random.Generator, z: np.ndarray) -> np.ndarray:
        return rng.uniform(-2.0, 2.0, size=(*z.shape[:-1], self.nu))


SYSTEMS = {"polar_arm": PolarArm, "two_link_arm": TwoLinkArm, "cart_pendulum": CartPendulum}


def simulate_episodes(system, n_episodes: int, steps: int, seed: int = 0, spread: float = 1.0) -> dict[str, np.ndarray]:
    """Roll out ``n_episodes`` episodes of ``steps`` transitions with random torques.

    Initial states are uniform in the system's box scaled by ``spread`` (a held-out set drawn with
    ``spread < 1`` stays inside the support of a training set drawn with 1, so rollout errors
    measure accuracy rather than extrapolation).

    Returns arrays in the layout of ``scripts/eval_dynamics.py``: ``z`` and ``z_next``
    (steps, n_episodes, 2 nq), ``u`` (steps, n_episodes, nu) and ``done`` (steps, n_episodes),
    all zero (each column is one episode, never reset).
    """
    rng = np.random.default_rng(seed)
    z = system.sample_states(rng, n_episodes, spread)
    zs, us, zn = [], [], []
    for _ in range(steps):
        u = system.sample_torques(rng, z)
        z_next = system.step(z, u)
        zs.append(z)
        us.append(u)
        zn.append(z_next)
        z = z_next
    done = np.zeros((steps, n_episodes))  # episodes are columns; none is reset inside
    return {"z": np.stack(zs), "u": np.stack(us), "z_next": np.stack(zn), "done": done}
