"""The LAPACK-free signed SVD of solver.linalg.svd_small (fixed-corotated stress and Hessian per particle)."""
import numpy as np
import pytest

from solver.linalg.svd_small import svd_signed_into


def _cases(d, rng):
    yield np.eye(d)
    yield np.zeros((d, d))
    yield np.diag(np.arange(1.0, d + 1.0))                 # distinct, sorted the wrong way
    yield -np.eye(d)                                         # inverted: det < 0
    for _ in range(300):
        yield rng.normal(size=(d, d))
        yield np.eye(d) + 1e-4 * rng.normal(size=(d, d))     # near rest: nearly equal σ
        A = rng.normal(size=(d, d))
        A[:, 0] = A[:, 1] * (1.0 + 1e-9)                     # nearly rank deficient
        yield A
        U0, _, V0 = np.linalg.svd(rng.normal(size=(d, d)))
        s0 = np.full(d, 0.7)
        s0[0] = 1.3                                          # a repeated singular value
        yield U0 @ np.diag(s0) @ V0


@pytest.mark.parametrize("d", [2, 3])
def test_signed_svd_reconstructs_with_rotations_and_the_sign_in_the_last_value(d):
    rng = np.random.default_rng(7)
    U = np.empty((d, d))
    s = np.empty(d)
    V = np.empty((d, d))
    S = np.empty((d, d))
    worst = 0.0
    for A in _cases(d, rng):
        svd_signed_into(np.ascontiguousarray(A), U, s, V, S)
        scale = max(np.abs(A).max(), 1.0)
        worst = max(worst, np.abs(U @ np.diag(s) @ V.T - A).max() / scale)
        assert np.abs(U.T @ U - np.eye(d)).max() < 1e-13
        assert np.abs(V.T @ V - np.eye(d)).max() < 1e-13
        assert np.linalg.det(U) > 0 and np.linalg.det(V) > 0
        assert np.all(np.diff(np.abs(s)) <= 1e-14 * scale) and np.all(s[:-1] >= 0)
        ref = np.linalg.svd(A, compute_uv=False)
        assert np.abs(np.abs(s) - ref).max() < 1e-13 * scale
        det = np.linalg.det(A)
        if abs(det) > 1e-12 * scale ** d:
            assert np.sign(s[-1]) == np.sign(det)
    assert worst < 1e-13
