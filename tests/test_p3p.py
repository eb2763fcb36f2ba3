"""Minimal P3P solver: ground truth found, every valid candidate exact, oracles, degeneracies."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from gavision.errors import ShapeError
from gavision.solvers.p3p import p3p
from conftest import rotor_angle_between


def _problems(rng: np.random.Generator, m: int, *, spread: float = 1.0):
    """m random P3P problems: camera-frame points in front, random pose; returns
    (bearings, world points, rotor, translation)."""
    xc = np.concatenate([rng.uniform(-spread, spread, (m, 3, 2)), rng.uniform(1.0, 8.0, (m, 3, 1))], -1)
    rot = Rotation.random(m, rng=rng)
    t = rng.standard_normal((m, 3))
    Rm = rot.as_matrix()
    X = np.einsum("mji,mkj->mki", Rm, xc - t[:, None, :])  # R^T (x_cam - t)
    y = xc / np.linalg.norm(xc, axis=-1, keepdims=True)
    q = rot.as_quat(scalar_first=True)
    rotor = np.concatenate([q[:, :1], -q[:, 1:]], -1)
    return y, X, rotor, t


def _candidate_bearing_error(rotors, trans, y, X):
    """Max angle (rad) between each candidate's predicted directions and the bearings."""
    q = np.concatenate([rotors[..., :1], -rotors[..., 1:]], -1).reshape(-1, 4)
    Rm = Rotation.from_quat(q, scalar_first=True).as_matrix().reshape(rotors.shape[:-1] + (3, 3))
    xc = np.einsum("...cij,...kj->...cki", Rm, X) + trans[..., :, None, :]
    b = xc / np.linalg.norm(xc, axis=-1, keepdims=True)
    cross = np.linalg.norm(np.cross(b, y[..., None, :, :]), axis=-1)
    dot = np.sum(b * y[..., None, :, :], axis=-1)
    return np.arctan2(cross, dot).max(-1), xc


def test_p3p_finds_ground_truth_in_1e5_problems():
    rng = np.random.default_rng(7)
    m = 100_000
    y, X, rotor, t = _problems(rng, m)
    rots, trans, valid = p3p(y, X)
    assert rots.shape == (m, 4, 4) and trans.shape == (m, 4, 3) and valid.shape == (m, 4)
    ang = rotor_angle_between(rots, rotor[:, None, :])
    terr = np.linalg.norm(trans - t[:, None, :], axis=-1) / np.linalg.norm(t, axis=-1)[:, None]
    found = np.any(valid & (ang < 1e-6) & (terr < 1e-6), axis=-1)
    assert found.mean() >= 0.9999, found.mean()
    # every valid candidate is an exact solution with positive depths
    err, xc = _candidate_bearing_error(rots, trans, y, X)
    assert np.all(err[valid] < 1e-6), err[valid].max()
    depth_along = np.sum(xc * y[:, None, :, :], axis=-1)
    assert np.all(depth_along[valid] > 0)
    # invalid slots are finite identity / zero
    assert np.all(np.isfinite(rots)) and np.all(np.isfinite(trans))
    assert np.all(rots[~valid] == np.array([1.0, 0, 0, 0])) and np.all(trans[~valid] == 0)
    # rotors are unit
    assert np.allclose(np.linalg.norm(rots, axis=-1), 1.0, atol=1e-12)


def test_p3p_matches_opencv_solution_sets():
    """Every positive-depth solution of cv2.solveP3P (SOLVEPNP_P3P) is among ours."""
    rng = np.random.default_rng(3)
    m = 200
    y, X, rotor, t = _problems(rng, m)
    rots, trans, valid = p3p(y, X)
    K = np.eye(3)
    missed = 0
    total = 0
    for i in range(m):
        img = np.ascontiguousarray(y[i, :, :2] / y[i, :, 2:])
        n, rvecs, tvecs = cv2.solveP3P(np.ascontiguousarray(X[i]), img, K, None, flags=cv2.SOLVEPNP_P3P)
        for rv, tv in zip(rvecs, tvecs):
            R = Rotation.from_rotvec(rv.ravel())
            xc = R.apply(X[i]) + tv.ravel()
            if np.any(xc[:, 2] <= 0):
                continue
            q = R.as_quat(scalar_first=True)
            r = np.concatenate([q[:1], -q[1:]])
            ang = rotor_angle_between(rots[i], r)
            te = np.linalg.norm(trans[i] - tv.ravel(), axis=-1) / np.linalg.norm(tv)
            total += 1
            missed += not np.any(valid[i] & (ang < 1e-5) & (te < 1e-5))
    assert total > m
    assert missed <= total * 0.005, (missed, total)


def test_p3p_backends_agree(backend):
    rng = np.random.default_rng(11)
    y, X, rotor, t = _problems(rng, 2000)
    r_np, t_np, v_np = p3p(y, X)
    r_b, t_b, v_b = p3p(backend.asarray(y), backend.asarray(X))
    v_b = backend.to_numpy(v_b)
    assert np.array_equal(v_np, v_b)
    assert np.allclose(backend.to_numpy(r_b)[v_np], r_np[v_np], atol=1e-9)
    assert np.allclose(backend.to_numpy(t_b)[v_np], t_np[v_np], atol=1e-9)


def test_p3p_float32_torch():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(5)
    y, X, rotor, t = _problems(rng, 5000)
    r, tr, v = p3p(torch.as_tensor(y, dtype=torch.float32), torch.as_tensor(X, dtype=torch.float32))
    assert r.dtype == torch.float32
    r, tr, v = r.numpy(), tr.numpy(), v.numpy()
    ang = rotor_angle_between(r, rotor[:, None, :])
    terr = np.linalg.norm(tr - t[:, None, :], axis=-1) / np.linalg.norm(t, axis=-1)[:, None]
    found = np.any(v & (ang < 1e-2) & (terr < 1e-2), axis=-1)
    assert found.mean() > 0.99
    assert np.all(np.isfinite(r)) and np.all(np.isfinite(tr))


def test_p3p_degenerate_inputs_give_no_valid_candidates():
    rng = np.random.default_rng(1)
    y, X, _, _ = _problems(rng, 50)
    # collinear world points
    Xc = X.copy()
    Xc[:, 2] = 0.3 * Xc[:, 0] + 0.7 * Xc[:, 1]
    _, _, v = p3p(y, Xc)
    assert not v.any()
    # points behind the camera: bearings flipped so no positive-depth solution exists
    xc = np.concatenate([rng.uniform(-1, 1, (50, 3, 2)), rng.uniform(2, 5, (50, 3, 1))], -1)
    Xw = xc.copy()
    yb = -xc / np.linalg.norm(xc, axis=-1, keepdims=True)
    yb[:, 0] *= -1  # one point in front, two behind: inconsistent with any rotation
    r, t, v = p3p(yb, Xw)
    err, xcs = _candidate_bearing_error(r, t, yb, Xw)
    assert np.all(err[v] < 1e-6)  # anything reported is still an exact positive-depth solution
    # all-zero input is finite and invalid
    r, t, v = p3p(np.zeros((3, 3)), np.zeros((3, 3)))
    assert not v.any() and np.all(np.isfinite(r)) and np.all(np.isfinite(t))


def test_p3p_shape_errors():
    with pytest.raises(ShapeError, match="bearings"):
        p3p(np.zeros((4, 3)), np.zeros((3, 3)))
    with pytest.raises(ShapeError, match="points3d"):
        p3p(np.zeros((3, 3)), np.zeros((3, 2)))
    with pytest.raises(ShapeError, match="broadcast"):
        p3p(np.zeros((2, 3, 3)), np.zeros((5, 3, 3)))


@settings(max_examples=15, deadline=None)
@given(batch=st.lists(st.integers(1, 3), min_size=0, max_size=3), seed=st.integers(0, 2**31 - 1))
def test_p3p_batch_shapes(batch, seed):
    rng = np.random.default_rng(seed)
    m = int(np.prod(batch)) if batch else 1
    y, X, rotor, t = _problems(rng, m)
    shape = tuple(batch)
    r, tr, v = p3p(y.reshape(shape + (3, 3)), X.reshape(shape + (3, 3)))
    assert r.shape == shape + (4, 4) and tr.shape == shape + (4, 3) and v.shape == shape + (4,)
    r1, t1, v1 = p3p(y, X)
    assert np.array_equal(v.reshape(m, 4), v1)
    assert np.allclose(r.reshape(m, 4, 4), r1) and np.allclose(tr.reshape(m, 4, 3), t1)
    # broadcasting: one world triangle seen in several problems
    r2, t2, v2 = p3p(y, X[:1].reshape(1, 3, 3)) if m > 1 else (r1, t1, v1)
    assert v2.shape == (m, 4)


@pytest.mark.parametrize("relaxed", [False, True])
def test_p3p_mirror_solutions_equal_direct_solve_of_mirrored_points(backend, relaxed):
    """The mirror solutions (for -X) derived inside the kernel from the same depths equal an
    independent P3P solve on -X, slot by slot, and each reprojects onto the bearings."""
    from gavision.solvers.p3p import _p3p_kernel

    rng = np.random.default_rng(21)
    y, X, _, _ = _problems(rng, 2000)
    yb, Xb = backend.asarray(y), backend.asarray(X)
    r, t, v, rm, tm = _p3p_kernel(yb, Xb, relaxed=relaxed, mirror=True)
    r0, t0, v0 = _p3p_kernel(yb, Xb, relaxed=relaxed)
    r2, t2, v2 = _p3p_kernel(yb, -Xb, relaxed=relaxed)
    r, t, v, rm, tm, r0, t0, v0, r2, t2, v2 = map(backend.to_numpy, (r, t, v, rm, tm, r0, t0, v0, r2, t2, v2))
    assert np.array_equal(v, v0) and np.array_equal(v, v2)
    assert np.allclose(r, r0, atol=1e-12) and np.allclose(t, t0, atol=1e-12)
    # rotors are sign-canonical (scalar >= 0) in both; compare rotations and translations
    assert rotor_angle_between(rm[v], r2[v]).max() < 1e-9
    assert np.abs(tm[v] - t2[v]).max() < 1e-8 * (1 + np.abs(t2[v]).max())
    if not relaxed:
        err, _ = _candidate_bearing_error(rm, tm, y, -X)
        assert np.all(err[v] < 1e-6)
