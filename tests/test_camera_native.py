"""The native camera model (cpp/include/gavision/camera_model.h via cpp/bind/camera.cpp)
against the array-API reference of gavision/camera.py, for every model: pinhole, radial,
OpenCV 5 / 8 / 12 / 14 coefficients, near and beyond max_radius, points behind and on the
camera plane, huge coordinates, float32 input, any batch shape. Independent oracles:
cv2.projectPoints and finite differences of the native projection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gavision.camera import Camera
from gavision.errors import NonFiniteError, ShapeError
from gavision.kernels.dispatch import native_for, set_native_enabled

pytestmark = pytest.mark.skipif(native_for(np.zeros(1)) is None, reason="native module not built")

CAMERAS = {
    "pinhole": Camera(fx=800.0, fy=780.0, cx=320.0, cy=240.0),
    "radial": Camera(fx=800.0, fy=800.0, cx=320.0, cy=240.0, k1=-0.25, k2=0.08),
    "opencv5": Camera(fx=700.0, fy=710.0, cx=300.0, cy=250.0, k1=-0.3, k2=0.1, p1=1e-3,
                      p2=-2e-3, k3=-0.02),
    "rational8": Camera(fx=700.0, fy=700.0, cx=320.0, cy=240.0, k1=0.4, k2=-0.1, p1=1e-3,
                        p2=5e-4, k3=0.02, k4=0.6, k5=-0.05, k6=0.01),
    "prism12": Camera(fx=650.0, fy=660.0, cx=320.0, cy=240.0, k1=-0.2, k2=0.05, p1=1e-3,
                      p2=-5e-4, k3=0.01, k4=0.05, k5=0.01, k6=0.001, s1=1e-3, s2=-1e-3,
                      s3=2e-3, s4=1e-4),
    "tilted14": Camera(fx=650.0, fy=660.0, cx=320.0, cy=240.0, k1=-0.2, k2=0.05, p1=1e-3,
                       p2=-5e-4, k3=0.01, k4=0.05, k5=0.01, k6=0.001, s1=1e-3, s2=-1e-3,
                       s3=2e-3, s4=1e-4, tau_x=0.03, tau_y=-0.02),
    # a strong calibration like OpenCV's 14-coefficient fit of the chessboard photos
    "strong14": Camera(fx=530.0, fy=530.0, cx=330.0, cy=250.0, k1=-40.0, k2=300.0, p1=1e-3,
                       p2=-1e-3, k3=80.0, k4=-40.0, k5=290.0, k6=120.0, s1=-0.01, s2=0.02,
                       s3=0.01, s4=-0.01, tau_x=0.01, tau_y=0.005),
}


def reference(fn):
    set_native_enabled(False)
    try:
        return fn()
    finally:
        set_native_enabled(True)


def points(rng, cam, m=400):
    """Camera-frame points over the field of view, a ring just inside and just outside
    max_radius, some behind the camera, on the camera plane and very far off axis."""
    r_max = cam.max_radius if math.isfinite(cam.max_radius) else 1.5
    a = rng.uniform(0, 2 * np.pi, m)
    r = np.concatenate([rng.uniform(0, min(r_max, 1.5), m - 60),
                        r_max * (1 + rng.uniform(-1e-3, 1e-3, 40)), rng.uniform(0, 3, 20)])
    z = rng.uniform(0.5, 20.0, m)
    X = np.stack([r * np.cos(a) * z, r * np.sin(a) * z, z], axis=-1)
    X[-20:-15, 2] *= -1  # behind
    X[-15:-12, 2] = 0.0  # on the camera plane
    X[-12:-10, :2] *= 1e14  # clamped
    return X


@pytest.mark.parametrize("name", list(CAMERAS))
def test_project_and_jacobian_match_the_reference(name):
    cam = CAMERAS[name]
    rng = np.random.default_rng(1)
    X = points(rng, cam)
    for batch in [(400,), (20, 20), (2, 5, 40)]:
        Xb = X.reshape(batch + (3,))
        nat = cam.project(Xb, jacobian=True, return_valid=True)
        ref = reference(lambda: cam.project(Xb, jacobian=True, return_valid=True))
        for a, b in zip(nat, ref):
            assert type(a) is np.ndarray and a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_array_equal(nat[2], ref[2])
        ok = ref[2]
        scale = np.abs(ref[0][ok]).max() + 1.0
        np.testing.assert_allclose(nat[0][ok], ref[0][ok], rtol=1e-12, atol=1e-12 * scale)
        js = np.abs(ref[1][ok]).max() + 1.0
        np.testing.assert_allclose(nat[1][ok], ref[1][ok], rtol=1e-10, atol=1e-12 * js)
        fin = np.isfinite(ref[0]).all(-1)  # outside `valid` both stay finite and agree loosely
        np.testing.assert_array_equal(np.isfinite(nat[0]).all(-1), fin)
        assert np.allclose(nat[0][fin], ref[0][fin], rtol=1e-9, atol=1e-9 * scale)
        # one flag at a time returns just that
        assert cam.project(Xb).shape == batch + (2,)
        assert cam.project(Xb, jacobian=True)[1].shape == batch + (2, 3)
        assert cam.project(Xb, return_valid=True)[1].dtype == bool


@pytest.mark.parametrize("name", ["radial", "tilted14", "strong14"])
def test_native_jacobian_against_finite_differences(name):
    cam = CAMERAS[name]
    rng = np.random.default_rng(2)
    X = points(rng, cam)[:300]
    _, J, ok = cam.project(X, jacobian=True, return_valid=True)
    r = np.hypot(X[:, 0], X[:, 1]) / np.abs(X[:, 2])
    ok &= r < 0.9 * cam.max_radius  # away from the fold, where the map is smooth at this step
    h = 1e-7 * np.linalg.norm(X, axis=-1)  # per point
    for k in range(3):
        d = np.zeros_like(X)
        d[:, k] = h
        num = (cam.project(X + d) - cam.project(X - d)) / (2 * h[:, None])
        err = np.abs(num - J[..., k])[ok]
        assert np.all(err <= 1e-5 * (np.abs(J[ok]).max(axis=(-1, -2))[:, None] + 1.0))


@pytest.mark.parametrize("n_dist", [None, 5, 8, 12, 14])
def test_project_matches_opencv(n_dist):
    cv2 = pytest.importorskip("cv2")
    cam = CAMERAS["tilted14"]
    d = None if n_dist is None else cam.dist[:n_dist] if n_dist <= len(cam.dist) else cam.dist
    if d is not None and len(d) < n_dist:
        d = np.concatenate([d, np.zeros(n_dist - len(d))])
    c2 = Camera.from_matrix(cam.K, d)
    rng = np.random.default_rng(3)
    X = rng.uniform([-1, -1, 2], [1, 1, 6], (200, 3))
    ref = cv2.projectPoints(X, np.zeros(3), np.zeros(3), c2.K,
                            None if d is None else np.asarray(d))[0].reshape(-1, 2)
    np.testing.assert_allclose(c2.project(X), ref, atol=1e-8)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_unproject_and_undistort_match_the_reference(name):
    cam = CAMERAS[name]
    rng = np.random.default_rng(4)
    X = points(rng, cam)
    X = X[X[:, 2] > 0]
    px = cam.project(X)
    px = np.concatenate([px, rng.uniform(-2000, 2000, (50, 2)), [[1e300, -1e300], [0.0, 1e12]]])
    for batch in [(len(px),), (1, len(px))]:
        p = px.reshape(batch + (2,))
        for kw in ({}, {"max_iterations": 3}, {"max_iterations": 0}, {"tolerance_px": 1e-4}):
            nb, nc = cam.unproject(p, return_converged=True, **kw)
            rb, rc = reference(lambda: cam.unproject(p, return_converged=True, **kw))
            assert nb.shape == rb.shape == batch + (3,) and nc.shape == rc.shape == batch
            np.testing.assert_allclose(np.linalg.norm(nb, axis=-1), 1.0, atol=1e-15 * 4)
            agree = nc == rc
            # convergence decisions agree except on points right at the tolerance
            assert agree.mean() > 0.98, (name, kw)
            both = nc & rc
            nx, ncx = cam.undistort(p, return_converged=True, **kw)
            rx, rcx = reference(lambda: cam.undistort(p, return_converged=True, **kw))
            np.testing.assert_array_equal(ncx, nc)
            b2 = ncx & rcx
            if "tolerance_px" not in kw:  # converged to 1e-9 px: the same point
                np.testing.assert_allclose(nb[both], rb[both], atol=1e-9)
                np.testing.assert_allclose(nx[b2], rx[b2], rtol=1e-8, atol=1e-10)
            else:  # converged to 1e-4 px: the reference iterates on while others have not
                xy = nx[b2]
                back = cam.project(np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], -1))
                lim = 2e-4 + 1e-14 * np.abs(p[b2]).sum(-1, keepdims=True)  # + the offset's ulps
                inside = np.abs(p[b2]).max(-1) < 1e9  # project clamps |x / z| at 1e12
                assert np.all((np.abs(back - p[b2]) <= lim)[inside])
        # round trip where converged
        y, c = cam.unproject(p[..., : len(X), :], return_converged=True)
        Xu = X / np.linalg.norm(X, axis=-1, keepdims=True)
        Xu = Xu.reshape(y.shape)
        c = c & cam.project(X, return_valid=True)[1].reshape(c.shape)
        r = (np.hypot(X[:, 0], X[:, 1]) / X[:, 2]).reshape(c.shape)
        c = c & (r < 0.9 * cam.max_radius)  # at the fold the inverse is ill-conditioned
        assert c.mean() > 0.5 and np.abs(y - Xu)[c].max() < 1e-9


def test_converged_points_reproject_within_the_tolerance():
    cam = CAMERAS["strong14"]
    rng = np.random.default_rng(5)
    X = points(rng, cam, 500)
    px = cam.project(X[cam.project(X, return_valid=True)[1]])
    y, conv = cam.unproject(px, return_converged=True)
    assert conv.mean() > 0.5
    back = cam.project(y[conv])
    assert np.abs(back - px[conv]).max() < 1e-6


def test_float32_and_lists_and_noncontiguous():
    cam = CAMERAS["tilted14"]
    rng = np.random.default_rng(6)
    X = rng.uniform([-1, -1, 2], [1, 1, 6], (100, 3))
    ref = reference(lambda: cam.project(X.astype(np.float32), jacobian=True))
    nat = cam.project(X.astype(np.float32), jacobian=True)
    assert nat[0].dtype == ref[0].dtype == np.float64  # numpy float32 is promoted, as before
    np.testing.assert_allclose(nat[0], ref[0], rtol=1e-12)
    np.testing.assert_allclose(nat[1], ref[1], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(cam.project(X.tolist()), cam.project(X), rtol=0, atol=1e-12)
    Xt = np.asfortranarray(X)
    np.testing.assert_allclose(cam.project(Xt), cam.project(X), rtol=0, atol=1e-12)
    px = cam.project(X)
    y32 = cam.unproject(px.astype(np.float32))
    r32 = reference(lambda: cam.unproject(px.astype(np.float32)))
    assert y32.dtype == r32.dtype
    np.testing.assert_allclose(y32, r32, atol=1e-12)
    np.testing.assert_allclose(cam.unproject(px[::2]), cam.unproject(px)[::2], atol=1e-15)
    assert cam.project(np.zeros((0, 3))).shape == (0, 2)
    assert cam.unproject(np.zeros((0, 2))).shape == (0, 3)


def test_torch_stays_on_the_reference():
    torch = pytest.importorskip("torch")
    cam = CAMERAS["tilted14"]
    rng = np.random.default_rng(7)
    X = rng.uniform([-1, -1, 2], [1, 1, 6], (50, 3))
    t = cam.project(torch.tensor(X))
    assert isinstance(t, torch.Tensor)
    np.testing.assert_allclose(t.numpy(), cam.project(X), atol=1e-9)
    yt = cam.unproject(torch.tensor(cam.project(X)))
    assert isinstance(yt, torch.Tensor)


def test_bad_input_raises_typed_errors_on_the_native_path():
    cam = CAMERAS["radial"]
    X = np.ones((5, 3))
    X[2, 1] = np.nan
    with pytest.raises(NonFiniteError, match="points_in_cam"):
        cam.project(X)
    X[2, 1] = np.inf
    with pytest.raises(NonFiniteError, match="points_in_cam"):
        cam.project(X, jacobian=True)
    px = np.ones((4, 2))
    px[0, 0] = np.nan
    with pytest.raises(NonFiniteError, match="pixels"):
        cam.unproject(px)
    with pytest.raises(NonFiniteError, match="pixels"):
        cam.undistort(px)
    # huge but finite values are not mistaken for NaN (x + y would overflow)
    assert np.all(np.isfinite(cam.project(np.array([[1e308, 1e308, 1e308]]))))
    assert np.all(np.isfinite(cam.unproject(np.array([[1e308, 1e308]]))))
    with pytest.raises(ShapeError, match="points_in_cam"):
        cam.project(np.ones((5, 2)))
    with pytest.raises(ShapeError, match="pixels"):
        cam.unproject(np.ones((5, 3)))


# ------------------------------------------------------------ property: any camera, any point
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_coef = st.floats(-2.0, 2.0, allow_nan=False, width=64)
_small = st.floats(-0.05, 0.05, allow_nan=False, width=64)


@settings(max_examples=60, deadline=None)
@given(k=st.lists(_coef, min_size=6, max_size=6), p=st.lists(_small, min_size=6, max_size=6),
       tau=st.lists(st.floats(-0.1, 0.1, allow_nan=False), min_size=2, max_size=2),
       seed=st.integers(0, 2**31 - 1))
def test_property_native_matches_reference_for_any_camera(k, p, tau, seed):
    cam = Camera(fx=600.0, fy=620.0, cx=320.0, cy=240.0, k1=k[0], k2=k[1], k3=k[2], k4=abs(k[3]),
                 k5=abs(k[4]), k6=abs(k[5]), p1=p[0], p2=p[1], s1=p[2], s2=p[3], s3=p[4], s4=p[5],
                 tau_x=tau[0], tau_y=tau[1])
    rng = np.random.default_rng(seed)
    X = points(rng, cam, 120)
    nat = cam.project(X, jacobian=True, return_valid=True)
    ref = reference(lambda: cam.project(X, jacobian=True, return_valid=True))
    np.testing.assert_array_equal(nat[2], ref[2])
    ok = ref[2]
    if ok.any():
        s = np.abs(ref[0][ok]).max() + 1.0
        np.testing.assert_allclose(nat[0][ok], ref[0][ok], rtol=1e-11, atol=1e-11 * s)
        js = np.abs(ref[1][ok]).max() + 1.0
        np.testing.assert_allclose(nat[1][ok], ref[1][ok], rtol=1e-9, atol=1e-11 * js)
    px = nat[0][ok]
    y, c = cam.unproject(px, return_converged=True)
    yr, cr = reference(lambda: cam.unproject(px, return_converged=True))
    assert (c == cr).mean() >= 0.95
    # Where tangential / prism / tilt terms fold the map inside max_radius (which only
    # counts the radial terms) a pixel has several preimages, and the two Newton paths may
    # end on different ones (the reference backtracks batch-wide, the kernel per point):
    # both are exact solutions, and they coincide on most points.
    both = c & cr
    for v in (y[both], yr[both]):
        back = cam.project(v)
        assert np.all(np.abs(back - px[both]) <= 1e-6 + 1e-12 * np.abs(px[both]))
    if both.any():
        assert np.mean(np.abs(y[both] - yr[both]).max(-1) < 1e-8) >= 0.8
