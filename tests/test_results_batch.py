"""Batched results behave as a batch (issue 21, point 6): ``est[i]``, ``est[mask]``,
``len(est)``, iteration and ``to_dict()`` on every result type, one implementation
(gavision.results.BatchResult); and the native API's OpenCV layouts and ``ransac=`` rule
(point 5) on the chessboard photos against OpenCV."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import pytest

import gavision as gv
from gavision.errors import OptionError, ShapeError
from gavision.results import BatchResult

cv2 = pytest.importorskip("cv2")
DATA = pathlib.Path(__file__).resolve().parents[1] / "examples" / "data"


@pytest.fixture(scope="module")
def board():
    objp = np.zeros((54, 3), np.float32)
    objp[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 25.0
    corners = []
    for name in sorted(DATA.glob("left*.jpg"))[:6]:
        gray = cv2.imread(str(name), cv2.IMREAD_GRAYSCALE)
        found, c = cv2.findChessboardCorners(gray, (9, 6))
        assert found
        corners.append(cv2.cornerSubPix(gray, c, (11, 11), (-1, -1), (3, 30, 1e-3)))
    _, K, dist, rvecs, tvecs = cv2.calibrateCamera([objp] * len(corners), corners,
                                                   gray.shape[::-1], None, None)
    return objp.astype(np.float64), [c.reshape(-1, 1, 2).astype(np.float64) for c in corners], K, dist


def _check_batch(est, batch_len):
    assert isinstance(est, BatchResult)
    assert len(est) == batch_len and est.shape[0] == batch_len
    one = est[1]
    assert type(one) is type(est) and one.shape == est.shape[1:]
    for f in dataclasses.fields(est):
        v, w = getattr(est, f.name), getattr(one, f.name)
        if isinstance(v, gv.Rotor):
            np.testing.assert_array_equal(np.asarray(w.components), np.asarray(v.components)[1])
        elif isinstance(v, BatchResult):
            assert w.shape == v.shape[1:]
        elif v is not None and np.ndim(v):
            np.testing.assert_array_equal(np.asarray(w), np.asarray(v)[1])
    mask = np.zeros(batch_len, bool)
    mask[[0, batch_len - 1]] = True
    sub = est[mask]
    assert len(sub) == 2 and np.array_equal(np.asarray(sub.success), np.asarray(est.success)[mask])
    assert len(est[1:3]) == 2 and len(est[[0, 0, 1]]) == 3
    items = list(est)
    assert len(items) == batch_len and all(type(e) is type(est) for e in items)
    d = est.to_dict()
    assert all(isinstance(v, np.ndarray) for v in d.values())
    flat = est.to_dict(flat=True)
    assert all(np.shape(v) == (batch_len,) for v in flat.values())
    with pytest.raises(TypeError):
        len(one)
    with pytest.raises(TypeError):
        one[0]
    return flat


def test_absolute_pose_batch_on_the_photos(board):
    objp, corners, K, dist = board
    cam = gv.Camera.from_matrix(K, dist)
    u = np.stack([c.reshape(-1, 2) for c in corners])
    est = gv.estimate_absolute_pose(u, np.broadcast_to(objp, u.shape[:-1] + (3,)), cam)
    flat = _check_batch(est, len(corners))
    assert {"rotor[0]", "translation[2]", "reprojection_rmse", "success"} <= set(flat)
    for i, c in enumerate(corners):  # est[i] is OpenCV's pose of photo i
        ok, r, t = cv2.solvePnP(objp, c, K, dist)
        np.testing.assert_allclose(np.asarray(est[i].translation), t[:, 0], atol=1e-5)
        R = est[i].rotor.as_matrix()
        np.testing.assert_allclose(R, cv2.Rodrigues(r)[0], atol=1e-7)
    rob = gv.estimate_absolute_pose(u, np.broadcast_to(objp, u.shape[:-1] + (3,)), cam, ransac=True)
    flat = _check_batch(rob, len(corners))
    assert "ransac_report.score" in flat
    assert len(rob.ransac_report) == len(corners)
    pd = pytest.importorskip("pandas")
    df = pd.DataFrame(rob.to_dict(flat=True))
    assert len(df) == len(corners) and bool(df["success"].all())


def test_every_result_type_indexes(rng):
    src = rng.normal(size=(4, 20, 3))
    R = gv.Rotor.random(4, rng=0)
    dst = R[:, None].apply(src) + 1.0
    _check_batch(gv.estimate_rotation(src, R[:, None].apply(src)), 4)
    _check_batch(gv.estimate_rigid(src, dst), 4)
    _check_batch(gv.estimate_rigid(src, dst, ransac={"threshold": 0.1}), 4)
    x1 = rng.uniform(100, 500, (3, 30, 2))
    Hm = np.array([[1.0, 0.01, 5], [0.0, 1.02, -3], [1e-5, 0, 1]])
    q = np.concatenate([x1, np.ones((3, 30, 1))], -1) @ Hm.T
    _check_batch(gv.estimate_homography(x1, q[..., :2] / q[..., 2:]), 3)
    with pytest.raises(ShapeError, match="1-D batch"):
        gv.estimate_rigid(src.reshape(2, 2, 20, 3), dst.reshape(2, 2, 20, 3)).to_dict(flat=True)


def test_native_api_takes_opencvs_layouts(board):
    objp, corners, K, dist = board
    cam = gv.Camera.from_matrix(K, dist)
    c = corners[0]  # (54, 1, 2), OpenCV's layout
    ref = gv.estimate_absolute_pose(c.reshape(-1, 2), objp, cam)
    for u, X in ((c, objp), (c, objp[:, None]), (c.reshape(-1, 2), objp[:, None])):
        est = gv.estimate_absolute_pose(u, X, cam)
        assert est.shape == () and bool(est.success)
        np.testing.assert_allclose(np.asarray(est.translation), np.asarray(ref.translation),
                                   atol=1e-9)
    est = gv.estimate_absolute_pose(c.reshape(1, -1, 2), objp, cam)  # (1, N, 2): batch of one
    assert est.shape == (1,) and bool(est.success[0])
    ok, r, t = cv2.solvePnP(objp, c, K, dist)
    np.testing.assert_allclose(np.asarray(ref.translation), t[:, 0], atol=1e-5)
    # 3D-3D: (N, 1, 3) next to (N, 3)
    a = objp + np.array([0, 0, 1.0])
    est = gv.estimate_rigid(a[:, None], a + 2.0)
    assert est.shape == () and np.allclose(np.asarray(est.translation), 2.0)


def test_ransac_keyword_is_one_rule_everywhere(board):
    objp, corners, K, dist = board
    cam = gv.Camera.from_matrix(K, dist)
    u = corners[0].reshape(-1, 2)
    a = objp + [0, 0, 1.0]
    calls = [
        lambda r: gv.estimate_absolute_pose(u, objp, cam, ransac=r),
        lambda r: gv.estimate_rigid(a, a + 1.0, ransac=r),
        lambda r: gv.estimate_rotation(a, a, ransac=r),
        lambda r: gv.estimate_homography(u, u + 1.0, ransac=r),
    ]
    for i, call in enumerate(calls):
        off = call(None)
        assert off.ransac_report is None if hasattr(off, "ransac_report") else True
        assert call(False).num_iterations.max() == off.num_iterations.max()
        thr = None if i == 0 or i == 3 else 0.5  # 3D-3D has no unit-free default threshold
        if thr is None:
            assert bool(call(True).success)
        assert bool(call({"threshold": 0.5 if i else 4.0}).success)
        assert bool(call(gv.RansacOptions(threshold=0.5 if i else 4.0)).success)
        with pytest.raises(OptionError, match="ransac"):
            call("yes")
        with pytest.raises(OptionError, match="unknown"):
            call({"treshold": 1.0})
