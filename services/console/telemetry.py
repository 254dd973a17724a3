"""What the operator console shows, gathered from the bus (pure: the server hands in decoded
messages with their local receipt time t in seconds, and asks for a `snapshot`).

The snapshot is a JSON-able dict: the assistive force F_a (12) with its age and whether the
master applies it, the commanded v_s (11), the master's tank, the vehicle (armed, mode,
altitude, GPS, link and heartbeat age), the estimation (features in view, the map's tracked and
lost counts, the inverse-depth uncertainty and, where the simulator publishes the truth, the
chi_tot error of the paper's Fig. 3, with their trends), the drops of every service, and the
features of the last image as pixels (tracked ones from their bearings, lost ones of the map
that fall in the image projected from the vehicle's position).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb

#: Points kept of each trend (2 Hz map: two minutes).
TREND_POINTS = 240


def project(K: np.ndarray, points_c: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of camera-frame points or bearings (N, 3) with z > 0 (pinhole K)."""
    uvw = np.asarray(points_c) @ K.T
    return uvw[:, :2] / uvw[:, 2, None]


def world_to_camera(points_w: np.ndarray, camera_w: np.ndarray) -> np.ndarray:
    """World ENU points (N, 3) in the downward camera's frame (x east, y south, z down) at
    camera_w (3,)."""
    d = np.asarray(points_w) - np.asarray(camera_w)
    return np.stack([d[:, 0], -d[:, 1], -d[:, 2]], axis=1)


def _age(t: float, since: float | None) -> float | None:
    return None if since is None else max(0.0, t - since)


def _xy(v: np.ndarray) -> list[float]:
    return [float(v[0]), float(v[1])]


def _pixels(ids: np.ndarray, uv: np.ndarray, tracked: bool) -> list[dict]:
    return [{"id": int(ids[i]), "u": float(uv[i, 0]), "v": float(uv[i, 1]), "tracked": tracked}
            for i in range(ids.size)]


class ConsoleTelemetry:
    """The latest of each message and the trends (module docstring)."""

    def __init__(self, force_timeout_s: float = 0.2) -> None:
        self.force_timeout_s = force_timeout_s
        self.uav: pb.UavState | None = None
        self.uav_t: float | None = None
        self.vehicle: pb.VehicleStatus | None = None
        self.vehicle_t: float | None = None
        self.force: pb.AssistiveForce | None = None
        self.force_t: float | None = None
        self.force_latency_s: float | None = None
        self.master: pb.MasterState | None = None
        self.master_t: float | None = None
        self.command: pb.VelocityCommand | None = None
        self.command_t: float | None = None
        self.gps: pb.GpsFix | None = None
        self.gps_t: float | None = None
        self.map: messages.FeatureMapArrays | None = None
        self.map_t: float | None = None
        self.bearings: tuple[np.ndarray, np.ndarray] | None = None
        self.camera: tuple[np.ndarray, tuple[int, int]] | None = None   # K, (width, height)
        self.truth: dict[int, np.ndarray] = {}
        self.drops: dict[str, int] = {}
        self.sigma_trend: deque[tuple[float, float]] = deque(maxlen=TREND_POINTS)
        self.chi_trend: deque[tuple[float, float]] = deque(maxlen=TREND_POINTS)
        self._t0: float | None = None

    def _clock(self, t: float) -> float:
        if self._t0 is None:
            self._t0 = t
        return t - self._t0

    # ---- inputs ----------------------------------------------------------------------------

    def on_uav(self, msg: pb.UavState, t: float) -> None:
        self.uav, self.uav_t = msg, t

    def on_vehicle(self, msg: pb.VehicleStatus, t: float) -> None:
        self.vehicle, self.vehicle_t = msg, t

    def on_force(self, msg: pb.AssistiveForce, t: float, now_ns: int) -> None:
        self.force, self.force_t = msg, t
        self.force_latency_s = max(0.0, (now_ns - msg.header.stamp_ns) * 1e-9)

    def on_master(self, msg: pb.MasterState, t: float) -> None:
        self.master, self.master_t = msg, t

    def on_command(self, msg: pb.VelocityCommand, t: float) -> None:
        self.command, self.command_t = msg, t

    def on_gps(self, msg: pb.GpsFix, t: float) -> None:
        self.gps, self.gps_t = msg, t

    def on_bearings(self, msg: pb.Bearings) -> None:
        self.bearings = messages.bearings_arrays(msg)

    def on_calibration(self, msg: pb.CameraCalibration) -> None:
        self.camera = (messages.intrinsics(msg)[0],
                       (msg.calibration.width, msg.calibration.height))

    def on_truth(self, msg: pb.FeatureTruth) -> None:
        ids, positions = messages.feature_truth_arrays(msg)
        self.truth = {int(ids[i]): positions[i] for i in range(ids.size)}

    def on_status(self, service: str, msg: pb.ServiceStatus) -> None:
        self.drops[service] = int(sum(msg.drops_by_key.values()))

    def on_map(self, msg: pb.FeatureMap, t: float) -> None:
        arrays = messages.feature_map_arrays(msg)
        self.map, self.map_t = arrays, t
        tracked = arrays.tracked
        clock = self._clock(t)
        sigma = float(np.sqrt(np.maximum(arrays.inverse_depth_var[tracked], 0.0)).sum())
        self.sigma_trend.append((clock, sigma))
        chi = self._chi_error(arrays)
        if chi is not None:
            self.chi_trend.append((clock, chi))

    def _chi_error(self, arrays: messages.FeatureMapArrays) -> float | None:
        """chi_tot: the sum of |chi - chi_true| over the tracked features with a known truth,
        chi_true = 1 / ||P_true - p_camera|| (None without truth or a vehicle position)."""
        if not self.truth or self.uav is None:
            return None
        known = np.array([arrays.tracked[i] and int(fid) in self.truth
                          for i, fid in enumerate(arrays.ids)])
        if not known.any():
            return None
        true = np.array([self.truth[int(fid)] for fid in arrays.ids[known]])
        depth = np.linalg.norm(true - messages.vector(self.uav.position_m), axis=1)
        return float(np.abs(arrays.inverse_depth[known] - 1.0 / depth).sum())

    # ---- output ----------------------------------------------------------------------------

    def features(self) -> list[dict]:
        """Pixels of the last image's tracked features, and of the map's lost features that
        project into the image, with their ids."""
        if self.camera is None:
            return []
        K, (w, h) = self.camera
        tracked: list[dict] = []
        if self.bearings is not None:
            ids, s = self.bearings
            front = s[:, 2] > 0.0
            tracked = _pixels(ids[front], project(K, s[front]), True)
        if self.map is None or self.uav is None:
            return tracked
        drawn = [f["id"] for f in tracked]
        lost = ~self.map.tracked & ~np.isin(self.map.ids, drawn)
        pts = world_to_camera(self.map.positions[lost], messages.vector(self.uav.position_m))
        front = pts[:, 2] > 0.0
        uv = project(K, pts[front])
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        return tracked + _pixels(self.map.ids[lost][front][inside], uv[inside], False)

    def snapshot(self, t: float) -> dict:
        """Everything the page shows, at local time t."""
        return {
            "force": self._force(t), "command": self._command(t), "master": self._master(t),
            "vehicle": self._vehicle(t), "estimation": self._estimation(t),
            "drops": dict(sorted(self.drops.items())), "features": self.features(),
            "image_size": None if self.camera is None else list(self.camera[1]),
        }

    def _force(self, t: float) -> dict:
        if self.force is None:
            return {"f_a": None}
        age = _age(t, self.force_t)
        fresh = age is not None and age <= self.force_timeout_s
        applied = bool(fresh and self.master is not None and self.master.force_fresh
                       and self.master.feedback_enabled)
        return {"f_a": _xy(messages.vector(self.force.f_a_n)), "age_s": age,
                "applied": applied, "stale": not fresh,
                "feedback_enabled": bool(self.master and self.master.feedback_enabled),
                "latency_s": self.force_latency_s,
                "features_in_view": int(self.force.features_in_view)}

    def _command(self, t: float) -> dict:
        if self.command is None:
            return {"v_s": None}
        v = messages.vector(self.command.v_s_mps)
        return {"v_s": _xy(v), "speed": float(np.hypot(*v)),
                "age_s": _age(t, self.command_t)}

    def _master(self, t: float) -> dict:
        if self.master is None:
            return {"seen": False}
        m = self.master
        return {"seen": True, "age_s": _age(t, self.master_t), "tank": bool(m.tank_enabled),
                "tank_level": m.tank_level, "tank_available": m.tank_available,
                "coupling_energy": m.coupling_energy,
                "stylus": _xy(m.x_m)}

    def _vehicle(self, t: float) -> dict:
        out: dict = {"state_age_s": _age(t, self.uav_t)}
        if self.uav is not None:
            u = self.uav
            out.update(altitude_m=u.position_m.z,
                       position_m=_xy(messages.vector(u.position_m)),
                       velocity_mps=_xy(messages.vector(u.velocity_mps)),
                       flight="hover" if u.mode == pb.FLIGHT_MODE_HOVER else "velocity")
        if self.gps is not None:
            cov = np.asarray(self.gps.position_covariance_m2).reshape(3, 3)
            out["gps"] = {"age_s": _age(t, self.gps_t),
                          "sigma_m": math.sqrt(max(0.0, np.trace(cov) / 3.0))}
        if self.vehicle is None:
            out["autopilot"] = None
            return out
        v = self.vehicle
        out.update(autopilot=v.autopilot or "?", connected=v.connected, armed=v.armed,
                   mode=v.mode, heartbeat_age_s=v.heartbeat_age_s,
                   command_fresh=v.command_fresh, event=v.event,
                   status_age_s=_age(t, self.vehicle_t))
        return out

    def _estimation(self, t: float) -> dict:
        out: dict = {"map_age_s": _age(t, self.map_t),
                     "sigma_trend": list(self.sigma_trend), "chi_trend": list(self.chi_trend)}
        if self.map is not None:
            tracked = int(self.map.tracked.sum())
            out.update(map_features=int(self.map.ids.size), tracked=tracked,
                       lost=int(self.map.ids.size) - tracked,
                       reinit_neighbours=int(self.map.reinitialisations_neighbours),
                       reinit_gps=int(self.map.reinitialisations_gps))
        return out
