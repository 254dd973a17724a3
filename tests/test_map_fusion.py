"""The fleet's map merging (services/map/fusion.py): two vehicles seeing the same features."""

from __future__ import annotations

import numpy as np
import pytest

from activeteleop.services.map.fusion import MergedMap, VehicleMap, merge

N_FEATURES = 400
#: two-sided 99 % band of chi^2_{3N} / 3N for N = 400 (mean NEES over features)
NEES_BAND = (0.90, 1.11)


def random_covariances(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    """SPD covariances with axes of very different lengths (m^2)."""
    a = rng.normal(size=(n, 3, 3))
    q, _ = np.linalg.qr(a)
    lengths = scale * rng.uniform(0.05, 1.0, (n, 3))
    return np.einsum("nij,nj,nkj->nik", q, lengths, q)


def sample(rng: np.random.Generator, truth: np.ndarray, cov: np.ndarray) -> np.ndarray:
    return truth + np.einsum("nij,nj->ni", np.linalg.cholesky(cov),
                             rng.normal(size=truth.shape))


def nees(m: MergedMap, truth: np.ndarray) -> float:
    e = m.positions - truth[m.ids]
    return float(np.mean(np.einsum("ni,ni->n", e, np.linalg.solve(m.covariances,
                                                                   e[..., None])[..., 0])) / 3)


def rmse(p: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((p - truth) ** 2, axis=1))))


@pytest.fixture
def two_vehicles() -> tuple[np.ndarray, VehicleMap, VehicleMap]:
    rng = np.random.default_rng(16)
    truth = rng.uniform(-70, 70, (N_FEATURES, 3))
    ids = np.arange(N_FEATURES)
    cov_a = random_covariances(rng, N_FEATURES, 0.3)
    cov_b = random_covariances(rng, N_FEATURES, 0.1)
    a = VehicleMap(ids, sample(rng, truth, cov_a), cov_a)
    b = VehicleMap(ids[::-1].copy(), sample(rng, truth, cov_b)[::-1].copy(), cov_b[::-1].copy())
    return truth, a, b


def test_fused_error_is_not_larger_than_either_and_nees_in_band(two_vehicles) -> None:
    truth, a, b = two_vehicles
    m = merge({"uav1": a, "uav2": b})
    assert m.ids.tolist() == list(range(N_FEATURES))
    rmse_a = rmse(a.positions, truth[a.ids])
    rmse_b = rmse(b.positions, truth[b.ids])
    assert rmse(m.positions, truth) < min(rmse_a, rmse_b)
    assert NEES_BAND[0] < nees(m, truth) < NEES_BAND[1]
    order_b = np.argsort(b.ids)
    for cov_in in (a.covariances, b.covariances[order_b]):
        gap = np.linalg.eigvalsh(cov_in - m.covariances)
        assert gap.min() > -1e-12


def test_intersection_stays_consistent_when_the_errors_are_shared() -> None:
    """Both vehicles with the same error (fully correlated): information fusion claims half
    the covariance it has, the intersection does not."""
    rng = np.random.default_rng(3)
    truth = rng.uniform(-70, 70, (N_FEATURES, 3))
    ids = np.arange(N_FEATURES)
    cov = random_covariances(rng, N_FEATURES, 0.2)
    shared = sample(rng, truth, cov)
    maps = {"uav1": VehicleMap(ids, shared, cov), "uav2": VehicleMap(ids, shared.copy(), cov)}
    independent = nees(merge(maps, "independent"), truth)
    intersection = nees(merge(maps, "intersection"), truth)
    assert independent > 1.6
    assert NEES_BAND[0] < intersection < NEES_BAND[1]


def test_intersection_covariance_is_no_larger_than_the_best_input(two_vehicles) -> None:
    truth, a, b = two_vehicles
    m = merge({"uav1": a, "uav2": b}, "intersection")
    assert NEES_BAND[0] * 0.4 < nees(m, truth) < NEES_BAND[1]
    best = np.minimum(np.trace(a.covariances, axis1=1, axis2=2),
                      np.trace(b.covariances[np.argsort(b.ids)], axis1=1, axis2=2))
    assert np.all(np.trace(m.covariances, axis1=1, axis2=2) <= best * (1 + 1e-12))


def test_contributors_and_features_of_one_vehicle() -> None:
    eye = np.tile(np.eye(3), (2, 1, 1))
    a = VehicleMap(np.array([1, 5]), np.array([[0.0, 0, 0], [1, 1, 1]]), eye)
    b = VehicleMap(np.array([5, 9]), np.array([[3.0, 1, 1], [7, 7, 7]]), 3 * eye)
    m = merge({"uav2": b, "uav1": a})
    assert m.vehicles == ("uav1", "uav2")
    assert m.ids.tolist() == [1, 5, 9]
    assert m.contributors_of(1) == ("uav1",)
    assert m.contributors_of(5) == ("uav1", "uav2")
    assert m.contributors_of(9) == ("uav2",)
    np.testing.assert_allclose(m.positions[0], [0, 0, 0])
    np.testing.assert_allclose(m.positions[2], [7, 7, 7])
    np.testing.assert_allclose(m.covariances[2], 3 * np.eye(3))
    np.testing.assert_allclose(m.positions[1], [1.5, 1, 1])
    np.testing.assert_allclose(m.covariances[1], 0.75 * np.eye(3))
    with pytest.raises(KeyError):
        m.contributors_of(2)


def test_empty_and_malformed_maps() -> None:
    for fusion in ("independent", "intersection"):
        m = merge({}, fusion)
        assert m.ids.size == 0 and m.positions.shape == (0, 3)
    with pytest.raises(ValueError, match="unique"):
        VehicleMap(np.array([1, 1]), np.zeros((2, 3)), np.tile(np.eye(3), (2, 1, 1)))
    with pytest.raises(ValueError, match=r"positions \(n, 3\)"):
        VehicleMap(np.array([1]), np.zeros((2, 3)), np.tile(np.eye(3), (1, 1, 1)))
    with pytest.raises(ValueError, match="fusion must be one of"):
        merge({}, "mean")  # type: ignore[arg-type]
