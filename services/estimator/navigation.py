"""Navigation filter: the UAV's position and velocity from the commanded velocity, the 1 kHz
velocity measurements and the 10 Hz GPS fixes (a deviation from the paper, docs/models.md);
and `DeadReckoning`, the paper's camera position, for the estimator's "measured" input and as
a reference.

The paper's EKF predicts with the measured velocity (N_v = 0.5 I3 per sample). Averaged over an
image that is still (0.12 m/s)^2 at 1 kHz and 30 Hz, and with the camera nearly still the
bearing-chi coupling of (1) turns that noise into a pull of chi toward zero (the filter reads
"the bearings did not move although the camera did" as "the point is far"). The UAV of (8),
x_s' = v_s, flies the commanded velocity, so the velocity is known far better than one
measurement says: this filter fuses the command with the measurements.

Model, per horizontal axis, state (p, d) with d = v - v_cmd the tracking error of (8):
    p' = v_cmd + d,    d' = -d / tau + w,   Var(d) = sigma_d^2 in steady state,
d a first-order Gauss-Markov process (time constant tau = `tracking_time_s`, standard deviation
sigma_d = `tracking_std`). Velocity samples measure v_cmd + d with N_v, GPS fixes measure p with
N_GPS. The flight height is known (the plane z = altitude of (8)): the vertical axis keeps only
d_z, with v_cmd,z = 0. The command is held (zero-order) and, like the UAV's hover rule, taken as
zero once it is older than `command_timeout_s`.

The axes share their noise and measurement times, so one 2x2 covariance serves both horizontal
axes and one variance the vertical one; every step is a handful of float operations (it runs at
the velocity rate, 1 kHz). The model is linear; this is the Kalman filter of its Euler
discretisation between inputs (p += dt (v_cmd + d), no process noise on p), which at 1 kHz is
within about 2.5 % of the exact one (tau = 20 ms); the command in force at the end of an
interval is taken for all of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from activeteleop.protocol import paper
from activeteleop.services.common.checks import require_positive


@dataclass(frozen=True)
class NavigationConfig:
    """velocity_cov, gps_cov: the sensors' N_v and N_GPS per sample ((m/s)^2, m^2).
    tracking_std (m/s), tracking_time_s (s): how far and how long the UAV's velocity departs
    from the command (the stationary standard deviation and correlation time of d).
    initial_position_cov: m^2 per axis before the first GPS fix.
    resume_speed: m/s, the fastest the vehicle may have flown while the filter was down (a
    restarted estimator resumes from a checkpoint: `resume`)."""

    velocity_cov: float = paper.VELOCITY_COV
    gps_cov: float = paper.GPS_COV
    tracking_std: float = 0.05
    tracking_time_s: float = 0.02
    altitude: float = paper.FLIGHT_ALTITUDE_M
    command_timeout_s: float = 0.5
    initial_position_cov: float = 1e6
    resume_speed: float = 3.0

    def __post_init__(self) -> None:
        require_positive(self, ("velocity_cov", "gps_cov", "tracking_std", "tracking_time_s"))


class NavigationFilter:
    """Linear Kalman filter of (p, d) per axis (see the module docstring). Call `command`,
    `velocity` and `gps` in time order; `estimate` reads the state at the last call."""

    def __init__(self, config: NavigationConfig) -> None:
        self.config = config
        self.position = np.array([0.0, 0.0, config.altitude])
        self.tracking_error = np.zeros(3)
        self._v_cmd = np.zeros(3)
        self._command_time = -math.inf
        self._time: float | None = None
        sigma2 = config.tracking_std**2
        # horizontal (p, d) covariance, shared by x and y, and the vertical d variance
        self._pp = config.initial_position_cov
        self._pd = 0.0
        self._dd = sigma2
        self._dd_z = sigma2
        self._resumed = False
        self._resumed_at: tuple[np.ndarray, float] | None = None

    # ---- checkpoints ----------------------------------------------------------------------
    _STATE = ("position", "tracking_error", "_v_cmd")
    _SCALARS = ("_command_time", "_pp", "_pd", "_dd", "_dd_z")

    def state(self) -> dict[str, np.ndarray]:
        """The filter's state as arrays, for a checkpoint (`resume`)."""
        out = {name.strip("_"): np.array(getattr(self, name), dtype=float)
               for name in self._STATE + self._SCALARS}
        out["time"] = np.array(np.nan if self._time is None else self._time)
        return out

    def resume(self, state: dict[str, np.ndarray]) -> None:
        """The state of a checkpoint. The time since it was taken is unknown until the next
        input: its prediction then adds (resume_speed * gap)^2 to the position variance, since
        what the vehicle was commanded meanwhile was not seen."""
        values = {}
        for name in self._STATE:
            value = np.asarray(state[name.strip("_")], dtype=float)
            if value.shape != (3,) or not np.all(np.isfinite(value)):
                raise ValueError(f"checkpoint {name.strip('_')}: not a finite 3-vector")
            values[name] = value.copy()
        for name in self._SCALARS:
            values[name] = float(state[name.strip("_")])
        t = float(state["time"])
        for name, value in values.items():
            setattr(self, name, value)
        self._time = None if np.isnan(t) else t
        self._resumed = True
        self._resumed_at = (self.position.copy(), self._pp)

    def relocate(self, displacement: np.ndarray, displacement_cov: np.ndarray) -> None:
        """The vehicle moved by `displacement` (world, m) since the checkpoint it resumed from,
        as measured by the camera (FeatureMap.relocate): its position is the checkpoint's plus
        that, its variance the checkpoint's plus the measurement's, instead of the blind growth
        of `resume` (undone here)."""
        if self._resumed_at is None:
            return
        position, pp = self._resumed_at
        self.position[:2] = position[:2] + np.asarray(displacement, dtype=float)[:2]
        self._pp = pp + float(np.trace(np.asarray(displacement_cov)[:2, :2]) / 2.0)
        self._resumed_at = None

    # ---- inputs ---------------------------------------------------------------------------
    def command(self, t: float, v_s: np.ndarray) -> None:
        """The commanded planar velocity v_s of (8) from t on (held until the next one)."""
        self.predict(t)
        self._v_cmd = np.array([float(v_s[0]), float(v_s[1]), 0.0])
        self._command_time = t

    def velocity(self, t: float, v_world: np.ndarray) -> None:
        """A velocity measurement (world frame, N_v): z = v_cmd + d + noise."""
        self.predict(t)
        r = self.config.velocity_cov
        innovation = np.asarray(v_world, dtype=float) - self._commanded(t) - self.tracking_error
        s = self._dd + r
        k_p, k_d = self._pd / s, self._dd / s
        self.position[:2] += k_p * innovation[:2]
        self.tracking_error[:2] += k_d * innovation[:2]
        self._pp -= k_p * self._pd
        self._pd -= k_p * self._dd
        self._dd -= k_d * self._dd
        s_z = self._dd_z + r
        self.tracking_error[2] += self._dd_z / s_z * innovation[2]
        self._dd_z -= self._dd_z**2 / s_z

    def gps(self, t: float, position: np.ndarray) -> None:
        """A GPS fix of the horizontal position (N_GPS); its height is not used (known)."""
        self.predict(t)
        s = self._pp + self.config.gps_cov
        k_p, k_d = self._pp / s, self._pd / s
        innovation = np.asarray(position[:2], dtype=float) - self.position[:2]
        self.position[:2] += k_p * innovation
        self.tracking_error[:2] += k_d * innovation
        self._dd -= k_d * self._pd
        self._pd -= k_d * self._pp
        self._pp -= k_p * self._pp

    def predict(self, t: float) -> None:
        """Propagate the state and covariance to time t (no-op for t at or before the last)."""
        if self._time is None:
            self._time = t
            return
        dt = t - self._time
        if dt <= 0.0:
            return
        self._time = t
        if self._resumed:
            self._resumed = False
            self._pp += (self.config.resume_speed * dt) ** 2
        a = math.exp(-dt / self.config.tracking_time_s)
        q = self.config.tracking_std**2 * (1.0 - a * a)
        v = self._commanded(t) + self.tracking_error
        self.position[:2] += dt * v[:2]
        self.tracking_error *= a
        pd_dt = self._pd + dt * self._dd
        self._pp += dt * (self._pd + pd_dt)
        self._pd = a * pd_dt
        self._dd = a * a * self._dd + q
        self._dd_z = a * a * self._dd_z + q

    def _commanded(self, t: float | None) -> np.ndarray:
        """The command in force at t (zero before any input or once older than the time-out)."""
        if t is None or t - self._command_time > self.config.command_timeout_s:
            return np.zeros(3)
        return self._v_cmd

    # ---- outputs --------------------------------------------------------------------------
    def velocity_estimate(self) -> tuple[np.ndarray, float, float]:
        """The velocity (3,) at the last input's time and its horizontal and vertical variance
        (the covariance is diagonal); cheaper than `estimate` for per-sample use."""
        return self._commanded(self._time) + self.tracking_error, self._dd, self._dd_z

    def estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(position (3,), its covariance (3, 3), velocity (3,), its covariance (3, 3)), world
        frame, at the last input's time. The height is the known altitude (zero variance)."""
        velocity, var_h, var_z = self.velocity_estimate()
        position_cov = np.diag([self._pp, self._pp, 0.0])
        return self.position.copy(), position_cov, velocity, np.diag([var_h, var_h, var_z])


class DeadReckoning:
    """The last GPS fix moved by the measured velocity since: the paper's camera position. Its
    variance is N_GPS plus N_v dt^2 per velocity sample after the fix; before any fix the
    position is unknown (variance 1e6 m^2)."""

    def __init__(self, velocity_cov: float, gps_cov: float) -> None:
        self.velocity_cov = velocity_cov
        self.gps_cov = gps_cov
        self._fix: np.ndarray | None = None
        self._moved = np.zeros(3)
        self._moved_var = 0.0
        self._time: float | None = None

    def velocity(self, t: float, v_world: np.ndarray) -> None:
        """A measured velocity sample (world frame), held since the previous one."""
        if self._time is not None:
            dt = t - self._time
            self._moved += v_world * dt
            self._moved_var += self.velocity_cov * dt**2
        self._time = t

    def gps(self, t: float, position: np.ndarray) -> None:
        """A GPS fix of the camera position: the dead reckoning restarts from it."""
        self._fix = position
        self._moved = np.zeros(3)
        self._moved_var = 0.0

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """The camera position (3,) and its covariance (3, 3)."""
        if self._fix is None:
            return np.zeros(3), np.eye(3) * 1e6
        return self._fix + self._moved, np.eye(3) * (self.gps_cov + self._moved_var)
