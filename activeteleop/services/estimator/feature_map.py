"""The feature list L of Sec. V and its update, Alg. 2.

For every feature ever seen the map stores: the camera-frame estimate (s, chi) with covariance,
the world-frame estimate with covariance, the neighbour list (the features of the image in which
it was last tracked, with their camera-frame estimates at that image), and the status
tracked/lost. Tracked features are stepped by the batched EKF; a lost feature that re-enters the
view is re-initialised by (16) from at least N neighbours tracked in the current image, or else
from the GPS.

World-frame estimate: each tracked image gives the observation
``(c_GPS + R p_c, R Sigma_c R^T + N_GPS)`` (wnsUpdate of Alg. 2); the map fuses these
observations of a static point in information form. Successive camera-frame estimates are
correlated, so the fused covariance is optimistic; the fused mean averages out the GPS noise,
which is white in the paper's sensor model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from activeteleop.protocol import frames
from activeteleop.services.estimator import dynamics, ekf

TRACKED = "tracked"
LOST = "lost"


@dataclass(frozen=True)
class MapConfig:
    """min_neighbours: N of Alg. 2. use_neighbours: False gives the GPS-only re-initialisation
    baseline. The initial inverse depth assumes a point at mean_feature_height on the measured
    ray; its standard deviation spans half the range of heights [0, max_feature_height]."""

    min_neighbours: int = 3
    use_neighbours: bool = True
    altitude: float = 32.0
    mean_feature_height: float = 7.75
    max_feature_height: float = 15.5


@dataclass(frozen=True)
class FrameSnapshot:
    """Camera-frame Cartesian estimates of all features tracked in one image."""

    ids: np.ndarray
    p: np.ndarray
    cov: np.ndarray


@dataclass(frozen=True)
class Reinitialisation:
    feature_id: int
    method: str
    neighbours_used: int


@dataclass
class MapUpdate:
    """What one call of Alg. 2 did."""

    new: list[int] = field(default_factory=list)
    reinitialised: list[Reinitialisation] = field(default_factory=list)
    lost: list[int] = field(default_factory=list)


def initial_inverse_depth(config: MapConfig, bearings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """chi_0 and its standard deviation for new features seen along `bearings` (Alg. 2 line 9)."""
    down = np.clip(bearings[:, 2], 1e-3, None)
    chi0 = down / (config.altitude - config.mean_feature_height)
    chi_near = down / max(config.altitude - config.max_feature_height, 1e-3)
    chi_far = down / config.altitude
    return chi0, 0.5 * (chi_near - chi_far)


def cartesian_estimate(x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points s/chi (N, 3) and their first-order covariances (N, 3, 3)."""
    J = dynamics.cartesian_jacobian(x)
    return dynamics.cartesian_from_state(x), J @ P @ J.transpose(0, 2, 1)


def state_estimate(p: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s, chi) states (N, 4) and covariances (N, 4, 4) from Cartesian points and covariances."""
    J = dynamics.state_from_cartesian_jacobian(p)
    return dynamics.state_from_cartesian(p), J @ cov @ J.transpose(0, 2, 1)


def neighbour_translation(
    p_now: np.ndarray, cov_now: np.ndarray, p_then: np.ndarray, cov_then: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (16): new_T_old = mean(p_now - p_then), new_Sigma_old = sum(cov_now + cov_then) / n^2.

    The camera only translates, so a static point's camera-frame position moves by the opposite
    of the camera displacement; adding new_T_old maps an old camera-frame estimate to the new one.
    """
    n = p_now.shape[0]
    return (p_now - p_then).mean(axis=0), (cov_now + cov_then).sum(axis=0) / n**2


def _common_rows(
    sorted_ids: np.ndarray, order: np.ndarray, snapshot_ids: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the features present both now and in a snapshot: (rows now, rows in the
    snapshot), in snapshot order. sorted_ids = ids_now[order] with order = argsort(ids_now)."""
    if sorted_ids.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    pos = np.minimum(np.searchsorted(sorted_ids, snapshot_ids), sorted_ids.size - 1)
    match = sorted_ids[pos] == snapshot_ids
    return order[pos[match]], np.flatnonzero(match)


class FeatureMap:
    """The list L with batched storage; `update` is Alg. 2 (with the EKF step of line 13)."""

    def __init__(self, config: MapConfig, noise: ekf.EKFNoise, capacity: int = 64) -> None:
        self.config = config
        self.noise = noise
        self._index: dict[int, int] = {}
        self.ids = np.zeros(capacity, dtype=np.int64)
        self.x = np.zeros((capacity, 4))
        self.P = np.zeros((capacity, 4, 4))
        self.tracked = np.zeros(capacity, dtype=bool)
        self.world_info = np.zeros((capacity, 3, 3))
        self.world_eta = np.zeros((capacity, 3))
        self.snapshot_of = np.full(capacity, -1, dtype=np.int64)
        self.snapshots: dict[int, FrameSnapshot] = {}
        self._frame = 0
        self.reinit_counts = {"neighbours": 0, "gps": 0}

    def __len__(self) -> int:
        return len(self._index)

    def __contains__(self, feature_id: int) -> bool:
        return int(feature_id) in self._index

    def index_of(self, feature_id: int) -> int:
        return self._index[int(feature_id)]

    def _grow(self, needed: int) -> None:
        cap = self.ids.shape[0]
        if needed <= cap:
            return
        new_cap = max(needed, 2 * cap)

        def extend(a: np.ndarray, fill=0) -> np.ndarray:
            out = np.full((new_cap,) + a.shape[1:], fill, dtype=a.dtype)
            out[:cap] = a
            return out

        self.ids = extend(self.ids)
        self.x = extend(self.x)
        self.P = extend(self.P)
        self.tracked = extend(self.tracked, False)
        self.world_info = extend(self.world_info)
        self.world_eta = extend(self.world_eta)
        self.snapshot_of = extend(self.snapshot_of, -1)

    def _add(self, feature_ids: np.ndarray) -> np.ndarray:
        start = len(self._index)
        self._grow(start + feature_ids.size)
        idx = np.arange(start, start + feature_ids.size)
        for i, fid in zip(idx, feature_ids, strict=True):
            self._index[int(fid)] = int(i)
        self.ids[idx] = feature_ids
        return idx

    # ---- queries -------------------------------------------------------------------------
    def status(self, feature_id: int) -> str:
        return TRACKED if self.tracked[self.index_of(feature_id)] else LOST

    def neighbours(self, feature_id: int) -> np.ndarray:
        """Ids of the features that shared the last image in which this feature was tracked."""
        snap = self.snapshots[int(self.snapshot_of[self.index_of(feature_id)])]
        return snap.ids[snap.ids != feature_id]

    def camera_estimate(self, feature_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        idx = np.array([self._index[int(f)] for f in feature_ids], dtype=np.int64)
        return self.x[idx].copy(), self.P[idx].copy()

    def world_estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ids, positions (N, 3), covariances (N, 3, 3)) of the fused world-frame map."""
        n = len(self._index)
        cov = np.linalg.inv(self.world_info[:n])
        return self.ids[:n].copy(), np.einsum("nij,nj->ni", cov, self.world_eta[:n]), cov

    # ---- Alg. 2 --------------------------------------------------------------------------
    def update(
        self,
        feature_ids: np.ndarray,
        bearings: np.ndarray,
        v_cam: np.ndarray,
        omega_cam: np.ndarray,
        dt: float,
        velocity_cov: np.ndarray,
        camera_position: np.ndarray,
        camera_position_cov: np.ndarray,
    ) -> MapUpdate:
        """Alg. 2 for one image: feature ids (M,), measured unit bearings (M, 3), the measured
        camera velocity since the previous image, and the GPS camera position with covariance."""
        feature_ids = np.asarray(feature_ids, dtype=np.int64)
        report = MapUpdate()
        n_known = len(self._index)
        idx = np.array([self._index.get(int(f), -1) for f in feature_ids], dtype=np.int64)
        known = idx >= 0
        continuing = known.copy()
        continuing[known] = self.tracked[idx[known]]
        reentering = known & ~continuing
        fresh = ~known

        in_image = np.zeros(n_known, dtype=bool)
        in_image[idx[known]] = True
        newly_lost = self.tracked[:n_known] & ~in_image
        report.lost = self.ids[:n_known][newly_lost].tolist()
        self.tracked[:n_known] &= in_image

        noise = ekf.EKFNoise(
            velocity_cov=velocity_cov,
            rate_cov=self.noise.rate_cov,
            bearing_std=self.noise.bearing_std,
            process_std=self.noise.process_std,
        )
        ic = idx[continuing]
        if ic.size:
            x, P = ekf.predict(self.x[ic], self.P[ic], v_cam, omega_cam, dt, noise)
            self.x[ic], self.P[ic] = ekf.update(x, P, bearings[continuing], noise)

        ir = idx[reentering]
        if ir.size:
            self._reinitialise(ir, feature_ids[continuing], ic, camera_position,
                               camera_position_cov, report)
            self.x[ir], self.P[ir] = ekf.update(self.x[ir], self.P[ir], bearings[reentering], noise)

        if np.any(fresh):
            inew = self._add(feature_ids[fresh])
            chi0, chi_std = initial_inverse_depth(self.config, bearings[fresh])
            self.x[inew], self.P[inew] = ekf.initial_state(
                bearings[fresh], chi0, self.noise.bearing_std, chi_std
            )
            report.new = feature_ids[fresh].tolist()
            idx[fresh] = inew

        self._wns_update(idx, feature_ids, camera_position, camera_position_cov)
        return report

    def _reinitialise(
        self,
        ir: np.ndarray,
        continuing_ids: np.ndarray,
        ic: np.ndarray,
        camera_position: np.ndarray,
        camera_position_cov: np.ndarray,
        report: MapUpdate,
    ) -> None:
        p_now, cov_now = cartesian_estimate(self.x[ic], self.P[ic])
        order = np.argsort(continuing_ids)
        sorted_ids = continuing_ids[order]
        p_old, cov_old = cartesian_estimate(self.x[ir], self.P[ir])
        p_new = np.empty_like(p_old)
        cov_new = np.empty_like(cov_old)
        for k, i in enumerate(ir):
            snap = self.snapshots[int(self.snapshot_of[i])]
            rows_now, rows_then = _common_rows(sorted_ids, order, snap.ids)
            fid = int(self.ids[i])
            n = rows_now.size
            if self.config.use_neighbours and n >= self.config.min_neighbours:
                T, cov_T = neighbour_translation(
                    p_now[rows_now], cov_now[rows_now], snap.p[rows_then], snap.cov[rows_then]
                )
                p_new[k] = p_old[k] + T
                cov_new[k] = cov_old[k] + cov_T
                method = "neighbours"
            else:
                p_new[k], cov_new[k] = self._from_world(i, camera_position, camera_position_cov)
                method = "gps"
            self.reinit_counts[method] += 1
            report.reinitialised.append(Reinitialisation(fid, method, n))
        self.x[ir], self.P[ir] = state_estimate(p_new, cov_new)

    def _from_world(
        self, i: int, camera_position: np.ndarray, camera_position_cov: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Map the stored world-frame estimate into the current camera frame with the GPS."""
        cov_w = np.linalg.inv(self.world_info[i])
        p_w = cov_w @ self.world_eta[i]
        R = frames.R_CAMERA_FROM_WORLD
        p_c = R @ (p_w - camera_position)
        if p_c[2] <= 1.0:
            p_c[2] = 1.0
        return p_c, R @ cov_w @ R.T + camera_position_cov

    def _wns_update(
        self,
        idx: np.ndarray,
        feature_ids: np.ndarray,
        camera_position: np.ndarray,
        camera_position_cov: np.ndarray,
    ) -> None:
        """World-frame fusion, neighbour snapshot and status of the features in this image."""
        if idx.size:
            p_c, cov_c = cartesian_estimate(self.x[idx], self.P[idx])
            R = frames.R_WORLD_FROM_CAMERA
            p_w = camera_position + p_c @ R.T
            cov_w = R @ cov_c @ R.T + camera_position_cov
            info = np.linalg.inv(cov_w)
            self.world_info[idx] += info
            self.world_eta[idx] += np.einsum("nij,nj->ni", info, p_w)
            self.snapshots[self._frame] = FrameSnapshot(feature_ids.copy(), p_c, cov_c)
            self.snapshot_of[idx] = self._frame
            self.tracked[idx] = True
        live = set(np.unique(self.snapshot_of[: len(self._index)]).tolist())
        for key in [k for k in self.snapshots if k not in live]:
            del self.snapshots[key]
        self._frame += 1
