"""The master device (7) under the precompensation (10), integrated exactly at the haptic rate.

Model (7): M xdd + C xd + D xd = F_m + F_h + tau, with x in R^6 (3 translations, 3 rotations).
For a Phantom-Omni-class device we take M and D constant and diagonal over the small workspace,
so C = 0 (the configuration dependence of the Omni's inertia is neglected; documented in
docs/models.md). The local precompensating controller of [16],

    tau = -lambda (M xd + C x + D x),

turns (7) into M r' + C r + D r = rho (F_m + F_h) for r = rho xd + lambda rho x (10). With the
storage H_m = r^T M r / (2 rho) this gives H_m' = (F_m + F_h)^T r - r^T D r / rho, i.e. the
master is passive w.r.t. (F_h + F_m, r_m) as used in (14). (The paper writes the storage as
rho r^T M r / 2; the scaling by rho differs, the passivity argument is the same.)

The closed loop is linear, so each DOF is advanced with the exact zero-order-hold
discretisation of its 2x2 system: no stiffness problem although lambda = 1000 s^-1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from activeteleop.services.common.checks import require_positive
from activeteleop.services.common.coupling import DOF


def _diag6(translational: float, rotational: float) -> np.ndarray:
    return np.array([translational] * 3 + [rotational] * 3)


@dataclass(frozen=True)
class DeviceParams:
    """Documented parameters of a Phantom-Omni-class device and of the precompensation (10).

    mass: diagonal of M, kg for the three translations and kg m^2 for the rotations
        (about the Omni's apparent tip mass).
    damping: diagonal of D, N s/m and N m s/rad (small viscous friction).
    rho, lam: precompensation parameters of (10); the paper uses rho = 1/lambda = 0.001.
    max_force: the device's peak force (N); the Omni's is about 3.3 N.
    workspace: half-width of the translational workspace (m); the Omni's is about 0.08 m.
    """

    mass: np.ndarray = field(default_factory=lambda: _diag6(0.05, 1e-4))
    damping: np.ndarray = field(default_factory=lambda: _diag6(0.01, 2e-5))
    rho: float = 0.001
    lam: float = 1000.0
    max_force: float = 3.3
    workspace: float = 0.08

    def __post_init__(self) -> None:
        require_positive(self, ("rho", "lam", "max_force", "workspace"))
        for name in ("mass", "damping"):
            diag = np.asarray(getattr(self, name), dtype=float)
            if diag.shape != (DOF,):
                raise ValueError(f"DeviceParams.{name} must hold {DOF} diagonal entries, "
                                 f"got shape {diag.shape}")
            if not np.all(np.isfinite(diag) & (diag > 0)):
                raise ValueError(f"DeviceParams.{name} must be finite and > 0 (positive "
                                 f"definite diagonal), got {diag}")


def closed_loop_matrices(params: DeviceParams) -> tuple[np.ndarray, np.ndarray]:
    """Continuous closed loop per DOF: d/dt (x, xd) = A (x, xd) + B F; A (6,2,2), B (6,2)."""
    m = np.asarray(params.mass, dtype=float)
    d = np.asarray(params.damping, dtype=float)
    lam = params.lam
    A = np.zeros((DOF, 2, 2))
    A[:, 0, 1] = 1.0
    A[:, 1, 0] = -lam * d / m
    A[:, 1, 1] = -(d / m + lam)
    B = np.zeros((DOF, 2))
    B[:, 1] = 1.0 / m
    return A, B


def zoh_discretisation(params: DeviceParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH matrices (Phi (6,2,2), Gamma (6,2)) of the closed loop for a step dt."""
    A, B = closed_loop_matrices(params)
    Phi = np.empty_like(A)
    Gamma = np.empty_like(B)
    for j in range(DOF):
        aug = np.zeros((3, 3))
        aug[:2, :2] = A[j] * dt
        aug[:2, 2] = B[j] * dt
        E = expm(aug)
        Phi[j] = E[:2, :2]
        Gamma[j] = E[:2, 2]
    return Phi, Gamma


def precompensated_r(params: DeviceParams, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """r_m = rho xd + lambda rho x, eq. (10)."""
    return params.rho * xd + params.lam * params.rho * x


def storage(params: DeviceParams, r: np.ndarray) -> float:
    """H_m = r^T M r / (2 rho), the storage of the precompensated master."""
    return float(r @ (np.asarray(params.mass) * r)) / (2.0 * params.rho)


def precompensation_torque(params: DeviceParams, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """The local controller tau = -lambda (M xd + D x) (C = 0) realising (10) on the device."""
    return -params.lam * (np.asarray(params.mass) * xd + np.asarray(params.damping) * x)


class MasterDevice:
    """State of the device (x_m, xd_m) advanced exactly over steps of constant external force."""

    def __init__(self, params: DeviceParams, dt: float, x0: np.ndarray | None = None) -> None:
        self.params = params
        self.dt = dt
        self._Phi, self._Gamma = zoh_discretisation(params, dt)
        #: r after one step per unit of force, per DOF: precompensated_r of Gamma's columns
        self.r_per_force = precompensated_r(params, self._Gamma[:, 0], self._Gamma[:, 1])
        damping = np.asarray(params.damping, dtype=float)
        rate = damping / np.asarray(params.mass, dtype=float)
        #: int_0^dt e^{-rate t} dt and int_0^dt e^{-2 rate t} dt, per DOF (see dissipation)
        self._decay_integral = -np.expm1(-rate * dt) / rate
        self._decay_sq_integral = -np.expm1(-2.0 * rate * dt) / (2.0 * rate)
        self._damping_over_rho = damping / params.rho
        self.x = np.zeros(DOF) if x0 is None else np.asarray(x0, dtype=float).copy()
        self.xd = np.zeros(DOF)

    @property
    def r(self) -> np.ndarray:
        return precompensated_r(self.params, self.x, self.xd)

    def r_free(self) -> np.ndarray:
        """The r after one step without any external force. r is linear in (x, xd), so a step
        with force F gives r_free() + r_per_force * F (per DOF), what `step` computes."""
        P = self._Phi
        x, xd = self.x, self.xd
        return precompensated_r(self.params, P[:, 0, 0] * x + P[:, 0, 1] * xd,
                                P[:, 1, 0] * x + P[:, 1, 1] * xd)

    def dissipation(self, external_force: np.ndarray) -> float:
        """What the damping dissipates over the next step with this force held: the integral
        of r^T D r / rho over it (the dissipation term of H_m' = F^T r - r^T D r / rho).

        Over the step each DOF of (10) is first order, M r' + D r = rho F, so
        r(t) = c + (r_0 - c) e^{-t D/M} with c = rho F / D, and the integral is exact:
        c^2 dt + 2 c (r_0 - c) int e^{-t D/M} + (r_0 - c)^2 int e^{-2 t D/M}.
        (The square of the trapezoid (r_0 + r_dt) / 2 overestimates it, by about
        (dt D/M)^2 / 12 relative.)
        """
        c = self.params.rho * external_force / self.params.damping
        a = self.r - c
        integral = (c * c * self.dt + 2.0 * c * a * self._decay_integral
                    + a * a * self._decay_sq_integral)
        return float(self._damping_over_rho @ integral)

    def step(self, external_force: np.ndarray) -> None:
        """Advance one step with F_m + F_h held constant (zero-order hold)."""
        P, G = self._Phi, self._Gamma
        x, xd = self.x, self.xd
        self.x = P[:, 0, 0] * x + P[:, 0, 1] * xd + G[:, 0] * external_force
        self.xd = P[:, 1, 0] * x + P[:, 1, 1] * xd + G[:, 1] * external_force
