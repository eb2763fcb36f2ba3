"""gavision.camera: projection / undistortion against OpenCV and pycolmap, Jacobian against
finite differences and torch autograd, backends, z <= 0 behaviour and errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gavision.camera import Camera, as_camera
from gavision.errors import DTypeError, NonFiniteError, OptionError, ShapeError

try:
    import torch
except ImportError:  # pragma: no cover
    torch = None

try:
    import pycolmap
except ImportError:  # pragma: no cover
    pycolmap = None

W, H, F = 640, 480, 500.0
REALISTIC = {"k1": -0.3, "k2": 0.1, "p1": 1e-3, "p2": -5e-4, "k3": -0.02}
RATIONAL = {
    "k1": 0.2,
    "k2": -0.05,
    "p1": 2e-4,
    "p2": 3e-4,
    "k3": 0.01,
    "k4": 0.15,
    "k5": -0.02,
    "k6": 0.003,
}
THIN_PRISM = {**RATIONAL, "s1": 1e-3, "s2": -2e-3, "s3": 3e-3, "s4": 1e-4}
TILTED = {**THIN_PRISM, "tau_x": 0.02, "tau_y": -0.03}
CAMERAS = {
    "pinhole": Camera(fx=F, fy=F * 1.02, cx=318.0, cy=243.0, width=W, height=H),
    "realistic": Camera(fx=F, fy=F, cx=320.0, cy=240.0, **REALISTIC, width=W, height=H),
    "rational": Camera(fx=F, fy=490.0, cx=322.0, cy=238.0, **RATIONAL, width=W, height=H),
    "pincushion": Camera(fx=F, fy=F, cx=320.0, cy=240.0, k1=0.15, k2=0.02, width=W, height=H),
    "thin_prism": Camera(fx=F, fy=505.0, cx=321.0, cy=241.0, **THIN_PRISM, width=W, height=H),
    "tilted": Camera(fx=F, fy=495.0, cx=319.0, cy=239.0, **TILTED, width=W, height=H),
}
COLMAP_CAMERAS = [n for n in CAMERAS if n not in ("thin_prism", "tilted")]


def _cv_undistort(src, K, dist, crit):
    """cv2.undistortPoints with a termination criterion: OpenCV 5 takes it as the 7th
    argument, OpenCV 4 calls that overload undistortPointsIter."""
    if hasattr(cv2, "undistortPointsIter"):
        return cv2.undistortPointsIter(src, K, dist, None, None, crit)
    return cv2.undistortPoints(src, K, dist, None, None, None, crit)


def image_grid(step: float = 10.0) -> np.ndarray:
    """Pixels covering the whole image including its border."""
    u, v = np.meshgrid(np.arange(0.0, W + 1e-9, step), np.arange(0.0, H + 1e-9, step))
    return np.stack([u.ravel(), v.ravel()], axis=-1)


def cv2_project(cam: Camera, X: np.ndarray) -> np.ndarray:
    p, _ = cv2.projectPoints(
        np.ascontiguousarray(X.reshape(-1, 3)), np.zeros(3), np.zeros(3), cam.K, cam.dist
    )
    return p[:, 0].reshape(X.shape[:-1] + (2,))


def points_in_view(rng, n: int, cam: Camera) -> np.ndarray:
    """Camera-frame points whose pixels fall inside the image, depth 0.5..20."""
    xy = cam.undistort(rng.uniform(0, 1, (n, 2)) * [W, H])
    z = rng.uniform(0.5, 20.0, (n, 1))
    return np.concatenate([xy * z, z], axis=-1)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_project_matches_opencv(name, backend, rng):
    cam = CAMERAS[name]
    X = np.concatenate([points_in_view(rng, 500, cam), rng.normal(0, 1, (100, 3)) + [0, 0, 3]])
    px = backend.to_numpy(cam.project(backend.asarray(X)))
    np.testing.assert_allclose(px, cv2_project(cam, X), rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_undistort_matches_opencv_over_whole_image(name, backend):
    cam = CAMERAS[name]
    pix = image_grid(8.0)
    xy, conv = cam.undistort(backend.asarray(pix), return_converged=True)
    xy = backend.to_numpy(xy)
    assert bool(backend.to_numpy(conv).all())
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-16)
    ref = _cv_undistort(pix[:, None], cam.K, cam.dist, crit)[:, 0]
    # differences measured in pixels of the undistorted image
    assert np.max(np.abs(xy - ref) * [cam.fx, cam.fy]) < 1e-6
    # and forward projection of the result gives back the pixel (our own criterion)
    X = np.concatenate([xy, np.ones((len(xy), 1))], axis=-1)
    assert np.max(np.abs(cv2_project(cam, X) - pix)) < 1e-8


@pytest.mark.parametrize("name", list(CAMERAS))
def test_unproject_project_round_trip(name, backend, rng):
    cam = CAMERAS[name]
    X = points_in_view(rng, 1000, cam)
    b = backend.to_numpy(cam.unproject(cam.project(backend.asarray(X))))
    np.testing.assert_allclose(b, X / np.linalg.norm(X, axis=-1, keepdims=True), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(b, axis=-1), 1.0, atol=1e-15)
    pix = image_grid(20.0)
    bb = cam.unproject(backend.asarray(pix))
    back = backend.to_numpy(cam.project(bb))
    assert np.max(np.abs(back - pix)) < 1e-8
    assert np.all(backend.to_numpy(bb)[:, 2] > 0)


@pytest.mark.parametrize("name", list(CAMERAS))
def test_jacobian_matches_finite_differences(name, rng):
    cam = CAMERAS[name]
    X = np.concatenate([points_in_view(rng, 200, cam), [[0.3, -0.2, -2.0]]])  # one behind
    px, J = cam.project(X, jacobian=True)
    assert J.shape == (201, 2, 3)
    np.testing.assert_array_equal(px, cam.project(X))
    h = 1e-6
    fd = np.empty_like(J)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h * np.maximum(1.0, np.abs(X[:, k : k + 1]))[:, 0].mean()
        fd[..., k] = (cam.project(X + e) - cam.project(X - e)) / (2 * e[k])
    scale = 1.0 + np.abs(J).max(axis=(-1, -2), keepdims=True)
    assert np.max(np.abs(fd - J) / scale) < 1e-6


@pytest.mark.skipif(torch is None, reason="torch not installed")
@pytest.mark.parametrize("name", list(CAMERAS))
def test_jacobian_matches_torch_autograd(name, rng):
    cam = CAMERAS[name]
    X = torch.as_tensor(points_in_view(rng, 50, cam), dtype=torch.float64)
    _, J = cam.project(X, jacobian=True)
    # project is element-wise over points: the Jacobian of the sum over points is per point
    jac = torch.autograd.functional.jacobian(lambda x: cam.project(x).sum(0), X)  # (2, N, 3)
    np.testing.assert_allclose(J.numpy(), jac.permute(1, 0, 2).numpy(), atol=1e-9, rtol=1e-12)


@pytest.mark.skipif(torch is None, reason="torch not installed")
def test_torch_parity_and_dtypes(rng):
    cam = CAMERAS["rational"]
    X = points_in_view(rng, 300, cam)
    ref, Jref = cam.project(X, jacobian=True)
    t64, J64 = cam.project(torch.as_tensor(X), jacobian=True)
    assert t64.dtype == torch.float64 and J64.dtype == torch.float64
    np.testing.assert_allclose(t64.numpy(), ref, atol=1e-12)
    np.testing.assert_allclose(J64.numpy(), Jref, atol=1e-12)
    t32 = cam.project(torch.as_tensor(X, dtype=torch.float32))
    assert t32.dtype == torch.float32
    np.testing.assert_allclose(t32.numpy(), ref, atol=1e-3)
    b32, conv = cam.unproject(t32, return_converged=True)
    assert b32.dtype == torch.float32 and bool(conv.all())
    np.testing.assert_allclose(
        b32.numpy(), X / np.linalg.norm(X, axis=-1, keepdims=True), atol=1e-5
    )
    # lists compute in float64 numpy
    out = cam.project(X[:3].tolist())
    assert isinstance(out, np.ndarray) and out.dtype == np.float64


@settings(max_examples=25, deadline=None)
@given(shape=st.lists(st.integers(1, 3), min_size=0, max_size=3))
def test_batch_shapes(shape):
    cam = CAMERAS["realistic"]
    rng = np.random.default_rng(len(shape))
    X = rng.normal(0, 0.3, tuple(shape) + (3,)) + [0, 0, 2]
    px, J, valid = cam.project(X, jacobian=True, return_valid=True)
    assert px.shape == tuple(shape) + (2,) and J.shape == tuple(shape) + (2, 3)
    assert valid.shape == tuple(shape) and valid.dtype == bool
    np.testing.assert_allclose(px, cv2_project(cam, X), atol=1e-9)
    b, conv = cam.unproject(px, return_converged=True)
    assert b.shape == tuple(shape) + (3,) and conv.shape == tuple(shape)


def test_points_behind_or_on_camera_plane(rng):
    cam = CAMERAS["realistic"]
    X = np.array(
        [
            [0.1, 0.2, -1.0],
            [0.1, -0.2, 0.0],
            [0.0, 0.0, 0.0],
            [1e3, 1e3, 1e-300],
            [0.2, 0.1, 1.0],
            [-0.2, -0.1, -1.0],
        ]
    )
    px, J, valid = cam.project(X, jacobian=True, return_valid=True)
    assert np.all(np.isfinite(px)) and np.all(np.isfinite(J))
    # [3] is in front but 1e303 off-axis: beyond the fold of the distortion, so not valid
    np.testing.assert_array_equal(valid, [False, False, False, False, True, False])
    assert cam.project(X[3:4] * [1, 1, 0] + [0, 0, 1], return_valid=True)[1].tolist() == [False]
    # z < 0 is divided through, as OpenCV does: the mirrored point's pixel
    np.testing.assert_allclose(px[[0, 4, 5]], cv2_project(cam, X[[0, 4, 5]]), atol=1e-9)
    np.testing.assert_allclose(px[5], px[4], atol=1e-12)
    if torch is not None:
        p32 = cam.project(torch.as_tensor(X, dtype=torch.float32))
        assert bool(torch.isfinite(p32).all())


@pytest.mark.parametrize("name", ["realistic", "rational"])
def test_extreme_inputs_stay_finite(name, backend):
    cam = CAMERAS[name]
    tiny = np.nextafter(0.0, 1.0)
    X = np.array(
        [
            [0.0, 0.0, tiny],
            [1e300, -1e300, 1e-300],
            [1e10, 1.0, tiny],
            [1.0, 1.0, -tiny],
            [1e200, 1e200, 1e200],
            [-3.0, 2.0, 1e-3],
        ]
    )
    px, J, valid = cam.project(backend.asarray(X), jacobian=True, return_valid=True)
    assert np.all(np.isfinite(backend.to_numpy(px))) and np.all(np.isfinite(backend.to_numpy(J)))
    # 0-3: depth (numerically) zero or negative; 5: beyond the fold (realistic only)
    expected = [False, False, False, False, True, not np.isfinite(cam.max_radius)]
    np.testing.assert_array_equal(backend.to_numpy(valid), expected)
    pix = np.array([[1e30, -1e30], [1e8, 3.0], [-5e5, 2e5], [320.0, 240.0]])
    b, conv = cam.unproject(backend.asarray(pix), return_converged=True)
    b, conv = backend.to_numpy(b), backend.to_numpy(conv)
    assert np.all(np.isfinite(b)) and conv[3] and not conv[0]
    np.testing.assert_allclose(np.linalg.norm(b, axis=-1), 1.0, atol=1e-12)
    if torch is not None:
        X32 = torch.as_tensor(np.clip(X, -1e38, 1e38), dtype=torch.float32)
        X32[:, 2] = torch.where(X32[:, 2] == 0, torch.tensor(1e-45), X32[:, 2])
        p32, J32 = cam.project(X32, jacobian=True)
        assert bool(torch.isfinite(p32).all()) and bool(torch.isfinite(J32).all())
        b32 = cam.unproject(torch.as_tensor(pix, dtype=torch.float32))
        assert bool(torch.isfinite(b32).all())


def test_non_invertible_distortion_is_reported():
    # r_d = r (1 - 0.5 r^2) peaks at 0.544 for r = 0.816: corners (r_d ~ 1.0) have no preimage
    cam = Camera(fx=400.0, fy=400.0, cx=320.0, cy=240.0, k1=-0.5, width=W, height=H)
    pix = image_grid(40.0)
    xy, conv = cam.undistort(pix, return_converged=True)
    assert np.all(np.isfinite(xy))
    rd = np.linalg.norm((pix - [320, 240]) / 400.0, axis=-1)
    assert not conv[rd > 0.6].any()
    assert conv[rd < 0.5].all()
    b, conv2 = cam.unproject(pix, return_converged=True)
    np.testing.assert_array_equal(conv, conv2)
    assert np.all(np.isfinite(b))


@pytest.mark.parametrize("name", list(CAMERAS))
def test_max_radius_brute_force(name):
    cam = CAMERAS[name]
    r = np.linspace(0.0, 4.0, 400001)
    rd = cam.distort(r, np.zeros_like(r))[0]  # tangential terms vanish on y = 0 except p2 r^2
    rd = rd - cam.p2 * 3 * r**2
    dec = np.nonzero(np.diff(rd) <= 0)[0]
    expected = r[dec[0]] if dec.size else np.inf
    if np.isfinite(expected):
        assert abs(cam.max_radius - expected) < 1e-4
    else:
        assert cam.max_radius > 4.0
    # folding: a point just beyond the fold is flagged, one just inside is valid
    folded = Camera(fx=400.0, fy=400.0, cx=320.0, cy=240.0, k1=-0.5)
    rm = folded.max_radius
    X = np.array([[rm * 0.99, 0.0, 1.0], [rm * 1.01, 0.0, 1.0], [rm * 1.5, 0.0, 1.0]])
    px, valid = folded.project(X, return_valid=True)
    np.testing.assert_array_equal(valid, [True, False, False])
    assert px[2, 0] < px[1, 0]  # folded back towards the centre of the image
    _, conv = folded.unproject(px, return_converged=True)
    assert conv[0]


def test_from_matrix_K_dist_properties():
    K = np.array([[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
    cam = Camera.from_matrix(K, [-0.3, 0.1, 1e-3, -5e-4], width=640, height=480)
    np.testing.assert_array_equal(cam.K, K)
    np.testing.assert_array_equal(cam.dist, [-0.3, 0.1, 1e-3, -5e-4, 0.0])
    assert cam.image_size == (640, 480) and cam.is_distorted and not cam.is_rational
    rat = Camera.from_matrix(
        K, np.r_[REALISTIC_LIST := [-0.3, 0.1, 1e-3, -5e-4, -0.02], 0.1, 0, 0][None]
    )
    assert rat.dist.shape == (8,) and rat.k4 == 0.1 and rat.k3 == REALISTIC_LIST[4]
    assert Camera.from_matrix(K).dist.tolist() == [0.0] * 5
    assert Camera.from_matrix(K, np.zeros((5, 1))).image_size is None
    assert Camera.from_matrix(K) == Camera(fx=500, fy=510, cx=320, cy=240)
    if torch is not None:
        assert Camera.from_matrix(torch.as_tensor(K)) == Camera.from_matrix(K)
    assert hash(cam) == hash(Camera.from_matrix(K, cam.dist, width=640, height=480))


def test_errors():
    K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    with pytest.raises(ShapeError, match=r"K: expected shape \(3, 3\), got \(2, 3\)"):
        Camera.from_matrix(K[:2])
    with pytest.raises(ShapeError, match="dist"):
        Camera.from_matrix(K, [0.1, 0.2, 0.3])
    with pytest.raises(ShapeError, match="dist"):
        Camera.from_matrix(K, np.zeros(13))
    with pytest.raises(NonFiniteError, match="K"):
        Camera.from_matrix(np.where(np.eye(3) > 0, np.nan, K))
    with pytest.raises(NonFiniteError, match="dist"):
        Camera.from_matrix(K, [np.inf, 0, 0, 0])
    with pytest.raises(OptionError, match="skew"):
        Camera.from_matrix(K + [[0, 1, 0], [0, 0, 0], [0, 0, 0]])
    with pytest.raises(OptionError, match="K"):
        Camera.from_matrix(K * 2)
    with pytest.raises(OptionError, match="fx"):
        Camera(fx=0.0, fy=1.0, cx=0.0, cy=0.0)
    with pytest.raises(NonFiniteError, match="k1"):
        Camera(fx=1.0, fy=1.0, cx=0.0, cy=0.0, k1=float("nan"))
    with pytest.raises(OptionError, match="width"):
        Camera(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=-5)
    with pytest.raises(DTypeError, match="K"):
        Camera.from_matrix(np.array([["a"] * 3] * 3))
    cam = Camera.from_matrix(K)
    with pytest.raises(ShapeError, match="points_in_cam"):
        cam.project(np.zeros((4, 2)))
    with pytest.raises(NonFiniteError, match="points_in_cam"):
        cam.project([[0.0, np.nan, 1.0]])
    with pytest.raises(ShapeError, match="pixels"):
        cam.unproject(np.zeros((4, 3)))
    with pytest.raises(NonFiniteError, match="pixels"):
        cam.unproject([[np.inf, 0.0]])
    with pytest.raises(DTypeError, match="camera"):
        as_camera("K")
    with pytest.raises(OptionError, match="dist"):
        as_camera(cam, dist=[0, 0, 0, 0])


def test_as_camera():
    K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    cam = Camera.from_matrix(K, [0.1, 0, 0, 0])
    assert as_camera(cam) is cam
    assert as_camera(K, [0.1, 0, 0, 0]) == cam
    assert as_camera(K.tolist()) == Camera.from_matrix(K)
    with pytest.raises(ShapeError):
        as_camera(np.eye(4))


@pytest.mark.skipif(pycolmap is None, reason="pycolmap not installed")
@pytest.mark.parametrize(
    "model,params",
    [
        ("SIMPLE_PINHOLE", [500.0, 320.0, 240.0]),
        ("PINHOLE", [500.0, 520.0, 320.0, 240.0]),
        ("SIMPLE_RADIAL", [500.0, 320.0, 240.0, -0.1]),
        ("RADIAL", [500.0, 320.0, 240.0, -0.2, 0.05]),
        ("OPENCV", [500.0, 510.0, 320.0, 240.0, -0.3, 0.1, 1e-3, -5e-4]),
        (
            "FULL_OPENCV",
            [500.0, 510.0, 320.0, 240.0, -0.3, 0.1, 1e-3, -5e-4, -0.02, 0.1, 0.01, 0.002],
        ),
    ],
)
def test_from_pycolmap_matches_pycolmap(model, params, rng):
    pc = pycolmap.Camera.create_from_model_name(1, model, 500.0, W, H)
    pc.params = params
    cam = Camera.from_pycolmap(pc)
    assert cam.image_size == (W, H)
    assert as_camera(pc) == cam
    X = points_in_view(rng, 200, cam)
    np.testing.assert_allclose(cam.project(X), pc.img_from_cam(X), atol=1e-9)
    pix = image_grid(40.0)
    ours, conv = cam.undistort(pix, return_converged=True)
    theirs = pc.cam_from_img(pix)
    # the FULL_OPENCV model folds before the image corners (r_d peaks at 0.735 < 0.794): there
    # COLMAP returns NaN and we report converged=False, at exactly the same pixels
    ok = np.isfinite(theirs).all(axis=-1)
    assert ok.mean() > 0.95
    np.testing.assert_array_equal(conv, ok)
    assert np.all(np.isfinite(ours))
    np.testing.assert_allclose(ours[ok] * cam.fx, theirs[ok] * cam.fx, atol=1e-5)


@pytest.mark.skipif(pycolmap is None, reason="pycolmap not installed")
@pytest.mark.parametrize("name", COLMAP_CAMERAS)
def test_to_pycolmap_round_trip(name, rng):
    cam = CAMERAS[name]
    pc = cam.to_pycolmap()
    assert Camera.from_pycolmap(pc) == cam
    X = points_in_view(rng, 100, cam)
    np.testing.assert_allclose(pc.img_from_cam(X), cam.project(X), atol=1e-9)
    assert pc.model_name == {"pinhole": "PINHOLE", "pincushion": "OPENCV"}.get(name, "FULL_OPENCV")


@pytest.mark.skipif(pycolmap is None, reason="pycolmap not installed")
def test_from_pycolmap_unsupported_model():
    pc = pycolmap.Camera.create_from_model_name(1, "OPENCV_FISHEYE", 500.0, W, H)
    with pytest.raises(OptionError, match="OPENCV_FISHEYE"):
        Camera.from_pycolmap(pc)
    with pytest.raises(DTypeError, match="pycolmap"):
        Camera.from_pycolmap(np.eye(3))


@settings(max_examples=30, deadline=None)
@given(
    k=st.lists(st.floats(-0.4, 0.4), min_size=8, max_size=8),
    p=st.lists(st.floats(-2e-3, 2e-3), min_size=2, max_size=2),
    f=st.floats(300.0, 1200.0),
)
def test_random_distortions_against_opencv(k, p, f):
    cam = Camera(
        fx=f,
        fy=f * 1.01,
        cx=321.0,
        cy=239.0,
        k1=k[0],
        k2=k[1] * 0.5,
        p1=p[0],
        p2=p[1],
        k3=k[2] * 0.1,
        k4=k[3],
        k5=k[4] * 0.5,
        k6=k[5] * 0.1,
    )
    pix = image_grid(32.0)
    xy, conv = cam.undistort(pix, return_converged=True)
    X = np.concatenate([xy, np.ones((len(xy), 1))], axis=-1)
    ref = cv2_project(cam, X)
    np.testing.assert_allclose(cam.project(X), ref, atol=1e-8 * (1 + np.abs(ref)).max())
    # wherever we claim convergence, the pixel is reproduced and the ray is before the fold
    assert np.max(np.abs(ref[conv] - pix[conv]), initial=0.0) < 1e-6
    assert np.all(np.hypot(xy[conv, 0], xy[conv, 1]) < cam.max_radius)
    # the image centre always converges
    assert conv[np.argmin(np.hypot(*(pix - [321.0, 239.0]).T))]


@pytest.mark.parametrize("n", [4, 5, 8, 12, 14])
def test_every_opencv_dist_length_matches_cv2(n, rng):
    K = np.array([[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
    full = [-0.3, 0.1, 1e-3, -5e-4, -0.02, 0.1, 0.01, 0.002, 1e-3, -2e-3, 3e-3, 1e-4, 0.02, -0.03]
    d = np.array(full[:n])
    cam = Camera.from_matrix(K, d.reshape(1, n))
    assert cam.dist.shape == ({4: 5}.get(n, n),)
    np.testing.assert_array_equal(cam.dist[:n], d)
    xy = rng.uniform(-0.6, 0.6, (300, 2))  # inside the one-to-one region of all five
    assert np.hypot(*xy.T).max() < cam.max_radius
    X = np.c_[xy, np.ones(300)] * rng.uniform(0.5, 20.0, (300, 1))
    ref = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, d)[0][:, 0]
    np.testing.assert_allclose(cam.project(X), ref, atol=1e-9)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-16)
    und = _cv_undistort(ref[:, None], K, d, crit)[:, 0]
    ours = cam.undistort(ref)
    np.testing.assert_allclose(ours, X[:, :2] / X[:, 2:], atol=1e-11)
    # where OpenCV's fixed-point iteration converged (its result reprojects onto the pixel)
    # it agrees with ours; it must converge over most of the image
    back = cv2.projectPoints(np.c_[und, np.ones(len(und))], np.zeros(3), np.zeros(3), K, d)[0]
    ok = np.abs(back[:, 0] - ref).max(axis=-1) < 1e-6
    assert ok.mean() > 0.9
    np.testing.assert_allclose(ours[ok] * 500.0, und[ok] * 500.0, atol=1e-7)


def test_tilt_matrix_is_opencvs():
    # the tilt homography alone (no other distortion), against cv2 on the pixel grid
    cam = Camera(fx=F, fy=F, cx=320.0, cy=240.0, tau_x=0.1, tau_y=-0.05)
    X = np.concatenate([image_grid(40.0) / F - 0.5, np.ones((len(image_grid(40.0)), 1))], -1)
    ref = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.K, cam.dist)[0][:, 0]
    np.testing.assert_allclose(cam.project(X), ref, atol=1e-9)
    assert cam.dist.shape == (14,) and cam.is_tilted and not cam.is_thin_prism
    np.testing.assert_allclose(Camera(fx=1.0, fy=1.0, cx=0.0, cy=0.0).tilt_matrix, np.eye(3))
    with pytest.raises(OptionError, match="tilt"):
        cam.to_pycolmap()


def test_tiny_skew_accepted_large_skew_refused():
    K = np.array([[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
    # what an RQ decomposition of P = K [R | t] leaves behind
    P = K @ np.hstack([cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))[0], [[0.1], [0.2], [3.0]]])
    Kd = cv2.decomposeProjectionMatrix(P)[0]
    Kd = Kd / Kd[2, 2]
    assert Camera.from_matrix(Kd).K == pytest.approx(K, abs=1e-9)
    tiny = K.copy()
    tiny[0, 1] = 1e-14 * 500
    assert Camera.from_matrix(tiny) == Camera.from_matrix(K)
    big = K.copy()
    big[0, 1] = 1e-6 * 500
    with pytest.raises(OptionError, match="skew"):
        Camera.from_matrix(big)


def test_poselib_dict_and_k_dist_pair(rng):
    K = np.array([[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]])
    d = [-0.3, 0.1, 1e-3, -5e-4]
    cam = Camera.from_matrix(K, d, width=W, height=H)
    pl = cam.to_poselib()
    assert pl["model"] == "OPENCV" and pl["width"] == W
    assert as_camera(pl) == cam
    assert as_camera((K, d)) == Camera.from_matrix(K, d)
    assert as_camera({"model": "SIMPLE_PINHOLE", "params": [500.0, 320.0, 240.0]}) == Camera(
        fx=500.0, fy=500.0, cx=320.0, cy=240.0
    )
    with pytest.raises(OptionError, match="FISHEYE"):
        as_camera({"model": "OPENCV_FISHEYE", "params": [1.0] * 8})
    with pytest.raises(OptionError, match="params"):
        as_camera({"model": "PINHOLE"})
    with pytest.raises(ShapeError, match="PINHOLE expects 4"):
        as_camera({"model": "PINHOLE", "params": [1.0, 2.0]})
    with pytest.raises(OptionError, match="twice"):
        as_camera((K, d), dist=d)
    try:
        import poselib
    except ImportError:  # pragma: no cover
        return
    # PoseLib's own projection of a camera-frame point agrees with ours
    X = points_in_view(rng, 50, cam)
    pc = poselib.Camera(pl["model"], pl["params"], pl["width"], pl["height"])
    np.testing.assert_allclose(pc.project(X[:, :2] / X[:, 2:]), cam.project(X), atol=1e-9)
    assert as_camera(pc) == cam  # a poselib.Camera object has the same model_name / params


@settings(max_examples=25, deadline=None)
@given(
    s=st.lists(st.floats(-5e-3, 5e-3), min_size=4, max_size=4),
    tau=st.lists(st.floats(-0.1, 0.1), min_size=2, max_size=2),
    k1=st.floats(-0.3, 0.3),
)
def test_random_thin_prism_and_tilt_against_opencv(s, tau, k1):
    cam = Camera(fx=600.0, fy=610.0, cx=321.0, cy=239.0, k1=k1, s1=s[0], s2=s[1], s3=s[2],
                 s4=s[3], tau_x=tau[0], tau_y=tau[1])
    g = np.stack(np.meshgrid(np.linspace(-0.5, 0.5, 9), np.linspace(-0.4, 0.4, 7)), -1)
    X = np.concatenate([g.reshape(-1, 2), np.ones((63, 1))], -1) * 2.0
    ref = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.K, cam.dist)[0][:, 0]
    px, J = cam.project(X, jacobian=True)
    np.testing.assert_allclose(px, ref, atol=1e-9)
    h = 1e-6
    fd = np.stack([(cam.project(X + h * e) - cam.project(X - h * e)) / (2 * h) for e in np.eye(3)], -1)
    np.testing.assert_allclose(J, fd, atol=1e-5 * (1 + np.abs(J).max()))
    xy, conv = cam.undistort(ref, return_converged=True)
    assert conv.all()
    np.testing.assert_allclose(xy, X[:, :2] / X[:, 2:], atol=1e-10)
