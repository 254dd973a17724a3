"""The feature list L of Sec. V and its update, Alg. 2.

For every feature ever seen the map stores: the camera-frame estimate (s, chi) with covariance,
the world-frame estimate with covariance, the neighbour list (the features of the image in which
it was last tracked, with their camera-frame estimates at that image), and the status
tracked/lost. Tracked features are stepped by the batched EKF; a lost feature that re-enters the
view is re-initialised by (16) from at least N neighbours tracked in the current image, or else
from the GPS.

World-frame estimate: each tracked image gives ``(c + R p_c, R Sigma_p R^T + Sigma_cam)``, p_c
and Sigma_p the camera-frame point and its covariance, c and Sigma_cam the camera position and
its covariance (wnsUpdate of Alg. 2; the paper's c is the
GPS fix, ours the navigation filter's). With ``world_fusion = "latest"`` (the paper's, the
default) the map keeps the latest image's: the camera-frame estimate and the navigation
filter's position each already hold everything measured so far, and their errors are
correlated from one image to the next, so nothing more can be gained by fusing images, and
the covariance stays honest. ``"information"`` fuses the images in information form as if they
were independent: the mean averages out a white position noise (raw GPS fixes), but the
covariance is optimistic.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from activeteleop.protocol import frames, paper
from activeteleop.services.estimator import dynamics, ekf

Status = Literal["tracked", "lost"]
Method = Literal["neighbours", "gps"]

#: The row of an id that is not in the map, and the snapshot of a row that has none yet.
NONE = -1


@dataclass(frozen=True)
class MapConfig:
    """min_neighbours: N of Alg. 2. use_neighbours: False gives the GPS-only re-initialisation
    baseline. world_fusion: how the images' world-frame estimates make the map (module doc).
    The initial inverse depth assumes a point at mean_feature_height on the measured
    ray; its standard deviation spans half the range of heights [0, max_feature_height]."""

    min_neighbours: int = 3
    use_neighbours: bool = True
    world_fusion: Literal["latest", "information"] = "latest"
    altitude: float = paper.FLIGHT_ALTITUDE_M
    mean_feature_height: float = paper.MAX_FEATURE_HEIGHT_M / 2
    max_feature_height: float = paper.MAX_FEATURE_HEIGHT_M

    def __post_init__(self) -> None:
        if self.world_fusion not in ("latest", "information"):
            raise ValueError("MapConfig.world_fusion must be 'latest' or 'information', "
                             f"not {self.world_fusion!r}")


@dataclass(frozen=True)
class FrameSnapshot:
    """Camera-frame Cartesian estimates of all features tracked in one image."""

    ids: np.ndarray
    p: np.ndarray
    cov: np.ndarray


@dataclass(frozen=True)
class Reinitialisation:
    """A lost feature back in view: how it was re-initialised, from how many neighbours."""

    feature_id: int
    method: Method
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


def reference_chi_variance(config: MapConfig) -> float:
    """Initial inverse-depth variance of a feature straight below the camera."""
    _, std = initial_inverse_depth(config, np.array([[0.0, 0.0, 1.0]]))
    return float(std[0] ** 2)


def cartesian_estimate(x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points s/chi (N, 3) and their first-order covariances (N, 3, 3)."""
    J = dynamics.cartesian_jacobian(x)
    return dynamics.cartesian_from_state(x), J @ P @ J.transpose(0, 2, 1)


def state_estimate(p: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s, chi) states (N, 4) and covariances (N, 4, 4) from Cartesian points and covariances."""
    J = dynamics.state_from_cartesian_jacobian(p)
    return dynamics.state_from_cartesian(p), J @ cov @ J.transpose(0, 2, 1)


def world_observation(
    p_c: np.ndarray, cov_c: np.ndarray, camera_position: np.ndarray,
    camera_position_cov: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """wnsUpdate's world-frame observation of camera-frame points (N, 3) with covariances
    (N, 3, 3), p_w = c + R p_c with R Sigma_c R^T + Sigma_cam, in information form:
    (Sigma_w^-1 (N, 3, 3), Sigma_w^-1 p_w (N, 3))."""
    R = frames.R_WORLD_FROM_CAMERA
    info = np.linalg.inv(R @ cov_c @ R.T + camera_position_cov)
    return info, np.einsum("nij,nj->ni", info, camera_position + p_c @ R.T)


def information_mean(info: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) and covariances (N, 3, 3) of information-form estimates (info, eta)."""
    cov = np.linalg.inv(info)
    return np.einsum("nij,nj->ni", cov, eta), cov


def neighbour_translation(
    p_now: np.ndarray, cov_now: np.ndarray, p_then: np.ndarray, cov_then: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (16): new_T_old = mean(p_now - p_then), new_Sigma_old = sum(cov_now + cov_then) / n^2.

    The camera only translates, so a static point's camera-frame position moves by the opposite
    of the camera displacement; adding new_T_old maps an old camera-frame estimate to the new one.
    """
    n = p_now.shape[0]
    return (p_now - p_then).mean(axis=0), (cov_now + cov_then).sum(axis=0) / n**2


def bearing_translation(
    p_then: np.ndarray, cov_then: np.ndarray, bearings_now: np.ndarray, bearing_std: float
) -> tuple[np.ndarray, np.ndarray]:
    """The camera's translation between two images from known points and new bearings alone:
    T with p_now = p_then + T (camera frame, as new_T_old of (16)), where each static point
    p_then (N, 3) with covariance (N, 3, 3) is now seen along the unit bearing b (N, 3).

    Least squares of the angular residuals b x (p + T) / |p| (each row block weighted by
    1/|p|^2, the projector I - b b^T = [b]x^T [b]x): H T = -sum w (I - b b^T) p with
    H = sum w (I - b b^T). Its covariance: the bearings' noise through H, bearing_std^2 H^-1,
    plus the points' own, each through dT/dp_i = -H^-1 w_i (I - b_i b_i^T). Needs two
    points not on one ray (H of full rank): ValueError otherwise."""
    b = bearings_now / np.linalg.norm(bearings_now, axis=1, keepdims=True)
    proj = np.eye(3) - b[:, :, None] * b[:, None, :]
    w = 1.0 / np.einsum("ni,ni->n", p_then, p_then)
    H = np.einsum("n,nij->ij", w, proj)
    if np.linalg.cond(H) > 1e8:
        raise ValueError("the points do not fix the translation (too few, or on one ray)")
    H_inv = np.linalg.inv(H)
    T = -H_inv @ np.einsum("n,nij,nj->i", w, proj, p_then)
    J = -w[:, None, None] * np.einsum("ij,njk->nik", H_inv, proj)
    cov = bearing_std**2 * H_inv + np.einsum("nij,njk,nlk->il", J, cov_then, J)
    return T, 0.5 * (cov + cov.T)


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
        self._count = 0
        self._row_of_id = np.full(capacity, NONE)
        self.ids = np.zeros(capacity, dtype=np.int64)
        self.x = np.zeros((capacity, 4))
        self.P = np.zeros((capacity, 4, 4))
        self.tracked = np.zeros(capacity, dtype=bool)
        self.world_info = np.zeros((capacity, 3, 3))
        self.world_eta = np.zeros((capacity, 3))
        self.snapshot_of = np.full(capacity, NONE)
        self.snapshots: dict[int, FrameSnapshot] = {}
        self._frame = 0
        self.reinit_counts: dict[Method, int] = {"neighbours": 0, "gps": 0}

    def __len__(self) -> int:
        return self._count

    def rows(self, feature_ids: np.ndarray) -> np.ndarray:
        """Storage rows of the given ids (NONE for ids not in the map). Ids are integers >= 0
        (marker ids); they index a lookup table, so no Python loop runs over features."""
        feature_ids = np.asarray(feature_ids, dtype=np.int64)
        if feature_ids.size and feature_ids.min() < 0:
            raise ValueError("feature ids must be integers >= 0")
        rows = np.full(feature_ids.shape, NONE)
        inside = feature_ids < self._row_of_id.size
        rows[inside] = self._row_of_id[feature_ids[inside]]
        return rows

    def __contains__(self, feature_id: int) -> bool:
        return bool(self.rows(np.array([feature_id]))[0] >= 0)

    def index_of(self, feature_id: int) -> int:
        """Storage row of one feature; KeyError if it is not in the map."""
        row = int(self.rows(np.array([feature_id]))[0])
        if row < 0:
            raise KeyError(feature_id)
        return row

    def _grow(self, needed: int) -> None:
        cap = self.ids.shape[0]
        if needed <= cap:
            return
        new_cap = max(needed, 2 * cap)

        def extend(a: np.ndarray, fill: float | bool = 0) -> np.ndarray:
            out = np.full((new_cap,) + a.shape[1:], fill, dtype=a.dtype)
            out[:cap] = a
            return out

        self.ids = extend(self.ids)
        self.x = extend(self.x)
        self.P = extend(self.P)
        self.tracked = extend(self.tracked, False)
        self.world_info = extend(self.world_info)
        self.world_eta = extend(self.world_eta)
        self.snapshot_of = extend(self.snapshot_of, NONE)

    def _add(self, feature_ids: np.ndarray) -> np.ndarray:
        start = self._count
        self._grow(start + feature_ids.size)
        top = int(feature_ids.max()) + 1
        if top > self._row_of_id.size:
            table = np.full(max(top, 2 * self._row_of_id.size), NONE)
            table[: self._row_of_id.size] = self._row_of_id
            self._row_of_id = table
        idx = np.arange(start, start + feature_ids.size)
        self._row_of_id[feature_ids] = idx
        self.ids[idx] = feature_ids
        self._count += feature_ids.size
        return idx

    # ---- queries -------------------------------------------------------------------------
    def status(self, feature_id: int) -> Status:
        return "tracked" if self.tracked[self.index_of(feature_id)] else "lost"

    def neighbours(self, feature_id: int) -> np.ndarray:
        """Ids of the features that shared the last image in which this feature was tracked."""
        snap = self.snapshots[int(self.snapshot_of[self.index_of(feature_id)])]
        return snap.ids[snap.ids != feature_id]

    def camera_estimate(self, feature_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the camera-frame states (M, 4) and covariances (M, 4, 4) of known ids."""
        idx = self.rows(feature_ids)
        if np.any(idx < 0):
            raise KeyError(np.asarray(feature_ids)[idx < 0].tolist())
        return self.x[idx].copy(), self.P[idx].copy()

    def _world_points(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return information_mean(self.world_info[idx], self.world_eta[idx])

    def world_estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ids, positions (N, 3), covariances (N, 3, 3)) of the fused world-frame map."""
        idx = np.arange(self._count)
        p, cov = self._world_points(idx)
        return self.ids[idx].copy(), p, cov

    # ---- checkpoints ---------------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        """Everything the map holds, as arrays (copies), for a checkpoint (`restore`)."""
        n = self._count
        frames_kept = sorted(self.snapshots)
        snaps = [self.snapshots[f] for f in frames_kept]
        return {
            "ids": self.ids[:n].copy(), "x": self.x[:n].copy(), "P": self.P[:n].copy(),
            "tracked": self.tracked[:n].copy(), "world_info": self.world_info[:n].copy(),
            "world_eta": self.world_eta[:n].copy(), "snapshot_of": self.snapshot_of[:n].copy(),
            "frame": np.array(self._frame),
            "reinit": np.array([self.reinit_counts["neighbours"], self.reinit_counts["gps"]]),
            "snap_frames": np.array(frames_kept, dtype=np.int64),
            "snap_sizes": np.array([s.ids.size for s in snaps], dtype=np.int64),
            "snap_ids": np.concatenate([s.ids for s in snaps]) if snaps
            else np.zeros(0, dtype=np.int64),
            "snap_p": np.concatenate([s.p for s in snaps]) if snaps else np.zeros((0, 3)),
            "snap_cov": np.concatenate([s.cov for s in snaps]) if snaps
            else np.zeros((0, 3, 3)),
        }

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """The map of a checkpoint (`state`), every feature lost: its camera-frame estimate is
        of the camera as it was, so the next image that shows it re-acquires it by id through
        Alg. 2's re-initialisation (from its neighbours, or from its world-frame estimate and
        the camera position). ValueError for arrays that do not fit together (nothing kept)."""
        ids = np.asarray(state["ids"], dtype=np.int64)
        n = ids.size
        shapes = {"x": (n, 4), "P": (n, 4, 4), "world_info": (n, 3, 3), "world_eta": (n, 3),
                  "snapshot_of": (n,), "tracked": (n,)}
        for name, shape in shapes.items():
            if np.shape(state[name]) != shape:
                raise ValueError(f"checkpoint {name}: shape {np.shape(state[name])}, not {shape}")
        sizes = np.asarray(state["snap_sizes"], dtype=np.int64)
        frames_kept = np.asarray(state["snap_frames"], dtype=np.int64)
        k = int(sizes.sum())
        if (sizes.size != frames_kept.size or np.shape(state["snap_ids"]) != (k,)
                or np.shape(state["snap_p"]) != (k, 3) or np.shape(state["snap_cov"]) != (k, 3, 3)):
            raise ValueError("checkpoint snapshots do not fit together")
        if n and (ids.min() < 0 or np.unique(ids).size != n):
            raise ValueError("checkpoint ids must be distinct integers >= 0")
        if not set(np.asarray(state["snapshot_of"]).tolist()) <= set(frames_kept.tolist()):
            raise ValueError("checkpoint: a feature's snapshot is missing")
        fresh = FeatureMap(self.config, self.noise, capacity=max(n, 1))
        if n:
            rows = fresh._add(ids)
            fresh.x[rows] = state["x"]
            fresh.P[rows] = state["P"]
            fresh.world_info[rows] = state["world_info"]
            fresh.world_eta[rows] = state["world_eta"]
            fresh.snapshot_of[rows] = state["snapshot_of"]
        starts = np.concatenate([[0], np.cumsum(sizes)])
        for f, a, b in zip(frames_kept.tolist(), starts[:-1], starts[1:], strict=True):
            fresh.snapshots[int(f)] = FrameSnapshot(np.asarray(state["snap_ids"][a:b]),
                                                    np.asarray(state["snap_p"][a:b]),
                                                    np.asarray(state["snap_cov"][a:b]))
        fresh._frame = int(state["frame"])
        neighbours, gps = (int(v) for v in state["reinit"])
        fresh.reinit_counts = {"neighbours": neighbours, "gps": gps}
        fresh.resumable = np.asarray(state["tracked"], dtype=bool).copy()
        self.__dict__.update(fresh.__dict__)

    def relocate(self, feature_ids: np.ndarray, bearings: np.ndarray, min_points: int = 3
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The first image after `restore`: the features that were tracked when the checkpoint
        was taken and are in view give the camera's translation since then from their bearings
        alone (bearing_translation); they are moved by it and tracked again, so that `update`
        continues them (and re-initialises the others from them, (16)). Returns (T, its
        covariance, the ids relocated), or None (fewer than min_points such features, or
        a degenerate geometry: `update` then re-initialises them all as usual)."""
        resumable = getattr(self, "resumable", None)
        if resumable is None:
            return None
        self.resumable = None
        feature_ids = np.asarray(feature_ids, dtype=np.int64)
        rows = self.rows(feature_ids)
        use = rows >= 0
        use[use] = resumable[rows[use]]
        if use.sum() < min_points:
            return None
        idx = rows[use]
        p_then, cov_then = cartesian_estimate(self.x[idx], self.P[idx])
        try:
            T, cov_T = bearing_translation(p_then, cov_then, bearings[use],
                                           self.noise.bearing_std)
        except (ValueError, np.linalg.LinAlgError):
            return None
        self.x[idx], self.P[idx] = state_estimate(p_then + T, cov_then + cov_T)
        self.tracked[idx] = True
        return T, cov_T, feature_ids[use]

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
        n_known = self._count
        idx = self.rows(feature_ids)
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

        noise = replace(self.noise, velocity_cov=velocity_cov)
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
        """updateGPS of Alg. 2 (line 22): the stored world-frame estimate mapped into the
        current camera frame with the GPS position, covariance R Sigma_W R^T + Sigma_GPS."""
        p_w, cov_w = self._world_points(np.array([i]))
        R = frames.R_CAMERA_FROM_WORLD
        p_c = R @ (p_w[0] - camera_position)
        # a GPS error larger than the depth would put the point behind the camera; keep it 1 m in
        # front so that the bearing stays defined (at 32 m with N_GPS = 7.5 I3 it is > 5 sigma)
        p_c[2] = max(p_c[2], 1.0)
        return p_c, R @ cov_w[0] @ R.T + camera_position_cov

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
            info, eta = world_observation(p_c, cov_c, camera_position, camera_position_cov)
            if self.config.world_fusion == "information":
                self.world_info[idx] += info
                self.world_eta[idx] += eta
            else:
                self.world_info[idx] = info
                self.world_eta[idx] = eta
            self.snapshots[self._frame] = FrameSnapshot(feature_ids.copy(), p_c, cov_c)
            self.snapshot_of[idx] = self._frame
            self.tracked[idx] = True
        live = set(np.unique(self.snapshot_of[: self._count]).tolist())
        for key in [k for k in self.snapshots if k not in live]:
            del self.snapshots[key]
        self._frame += 1
