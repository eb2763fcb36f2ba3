"""Pose and Similarity: group laws, 4x4 matrices, OpenCV rvec/tvec, pycolmap Rigid3d."""

from __future__ import annotations

import numpy as np
import pytest

import gavision as gv
from gavision import DTypeError, NonFiniteError, OptionError, ShapeError
from gavision.pose import Pose, Similarity


def _random_pose(rng, shape=(7,)):
    return Pose(gv.Rotor.random(shape=shape, rng=rng), rng.normal(size=shape + (3,)) * 5)


def test_group_laws_and_matrix(backend):
    rng = np.random.default_rng(0)
    P, Q = _random_pose(rng), _random_pose(rng)
    if backend.name == "torch":
        P = Pose(gv.Rotor(backend.asarray(P.rotor.components)), backend.asarray(P.translation))
    x = rng.normal(size=(7, 3))
    PQ = P * Q
    np.testing.assert_allclose(backend.to_numpy(PQ.apply(x)),
                               backend.to_numpy(P.apply(Q.apply(x))), atol=1e-12)
    np.testing.assert_allclose(backend.to_numpy(PQ.as_matrix()),
                               backend.to_numpy(P.as_matrix()) @ Q.as_matrix(), atol=1e-12)
    I = P.inv() * P
    np.testing.assert_allclose(backend.to_numpy(I.as_matrix()), np.broadcast_to(np.eye(4), (7, 4, 4)),
                               atol=1e-12)
    np.testing.assert_allclose(backend.to_numpy(P.apply(P.apply(x), inverse=True)), x, atol=1e-12)
    M = backend.to_numpy(P.as_matrix())
    hom = np.concatenate([x, np.ones((7, 1))], -1)
    np.testing.assert_allclose(backend.to_numpy(P >> x), np.einsum("nij,nj->ni", M, hom)[:, :3],
                               atol=1e-12)
    back = Pose.from_matrix(P.as_matrix())
    np.testing.assert_allclose(backend.to_numpy(back.as_matrix()), M, atol=1e-12)
    np.testing.assert_allclose(backend.to_numpy(Pose.from_matrix(M[:, :3]).as_matrix()), M,
                               atol=1e-12)
    # camera centre: the pose maps it to the origin
    np.testing.assert_allclose(backend.to_numpy(P.apply(P.center)), 0, atol=1e-12)
    assert P[2].shape == () and len(P) == 7


def test_batch_broadcast_and_mixed_backends():
    rng = np.random.default_rng(1)
    P = Pose(gv.Rotor.random(rng=rng), rng.normal(size=(4, 3)))
    assert P.shape == (4,) and P.rotor.shape == (4,)
    torch = pytest.importorskip("torch")
    Pt = Pose(gv.Rotor(torch.tensor(P.rotor.components)), P.translation)
    assert isinstance(Pt.translation, torch.Tensor)
    Pt2 = Pose(P.rotor, torch.tensor(P.translation))
    assert isinstance(Pt2.rotor.components, torch.Tensor)
    with pytest.raises(ShapeError, match="translation"):
        Pose(gv.Rotor.random(3, rng=0), np.zeros((4, 3)))
    with pytest.raises(NonFiniteError, match="translation"):
        Pose(gv.Rotor.identity(), [np.nan, 0, 0])
    with pytest.raises(DTypeError, match="rotor"):
        Pose(np.eye(3), np.zeros(3))
    with pytest.raises(ShapeError, match="last row"):
        Pose.from_matrix(np.ones((4, 4)))


def test_opencv_round_trip():
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(2)
    for k in range(20):
        P = _random_pose(rng, shape=())
        rvec, tvec = P.as_rvec_tvec()
        Rcv, _ = cv2.Rodrigues(rvec)
        np.testing.assert_allclose(Rcv, P.rotor.as_matrix(), atol=1e-12)
        X = rng.normal(size=(5, 3))
        K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
        img, _ = cv2.projectPoints(X, rvec, tvec, K, None)
        xc = P.apply(X)
        np.testing.assert_allclose(img[:, 0], (xc[:, :2] / xc[:, 2:]) * 500 + [320, 240],
                                   rtol=1e-10, atol=1e-8)
        Q = Pose.from_rvec_tvec(rvec.reshape(3, 1), tvec.reshape(3, 1))
        np.testing.assert_allclose(Q.as_matrix(), P.as_matrix(), atol=1e-12)
        # OpenCV's own output feeds straight back
        ok, rv2, tv2 = cv2.solvePnP(X, img, K, None, rvec=rvec.reshape(3, 1).copy(),
                                    tvec=tvec.reshape(3, 1).copy(), useExtrinsicGuess=True,
                                    flags=cv2.SOLVEPNP_ITERATIVE)
        assert ok
        np.testing.assert_allclose(Pose.from_opencv(rv2, tv2).as_matrix(), P.as_matrix(),
                                   atol=1e-6)


def test_pycolmap_round_trip():
    pycolmap = pytest.importorskip("pycolmap")
    rng = np.random.default_rng(3)
    for _ in range(20):
        P = _random_pose(rng, shape=())
        rig = P.to_pycolmap()
        assert isinstance(rig, pycolmap.Rigid3d)
        np.testing.assert_allclose(rig.matrix(), P.as_matrix()[:3], atol=1e-12)
        X = rng.normal(size=(4, 3))
        np.testing.assert_allclose(np.array([rig * x for x in X]), P.apply(X), atol=1e-12)
        np.testing.assert_allclose(Pose.from_pycolmap(rig).as_matrix(), P.as_matrix(),
                                   atol=1e-12)
    with pytest.raises(ShapeError, match="single pose"):
        _random_pose(rng).to_pycolmap()
    with pytest.raises(DTypeError, match="rigid"):
        Pose.from_pycolmap(object())


def test_from_estimate_and_spline():
    rng = np.random.default_rng(4)
    src = rng.normal(size=(20, 3))
    P = _random_pose(rng, shape=())
    est = gv.estimate_rigid(src, P.apply(src))
    Q = Pose.from_estimate(est)
    np.testing.assert_allclose(Q.as_matrix(), P.as_matrix(), atol=1e-10)
    with pytest.raises(DTypeError, match="est"):
        Pose.from_estimate(object())
    keys = _random_pose(rng, shape=(5,))
    t = np.arange(5.0)
    sp = gv.PoseSpline(t, keys)
    got = sp.pose(t)
    np.testing.assert_allclose(got.as_matrix(), keys.as_matrix(),
                               atol=1e-10)
    r, tr = sp(2.5)
    assert np.allclose(sp.pose(2.5).translation, tr)
    with pytest.raises(OptionError, match="translations"):
        gv.PoseSpline(t, keys, keys.translation)


def test_similarity():
    rng = np.random.default_rng(5)
    S = Similarity(rng.uniform(0.5, 2, size=6), gv.Rotor.random(6, rng=1), rng.normal(size=(6, 3)))
    T = Similarity(rng.uniform(0.5, 2, size=6), gv.Rotor.random(6, rng=2), rng.normal(size=(6, 3)))
    x = rng.normal(size=(6, 3))
    np.testing.assert_allclose((S * T).apply(x), S.apply(T.apply(x)), atol=1e-12)
    np.testing.assert_allclose((S * T).as_matrix(), S.as_matrix() @ T.as_matrix(), atol=1e-12)
    np.testing.assert_allclose((S.inv() * S).as_matrix(), np.broadcast_to(np.eye(4), (6, 4, 4)),
                               atol=1e-12)
    np.testing.assert_allclose(S.apply(S.apply(x), inverse=True), x, atol=1e-12)
    back = Similarity.from_matrix(S.as_matrix())
    np.testing.assert_allclose(back.scale, S.scale, rtol=1e-12)
    np.testing.assert_allclose(back.as_matrix(), S.as_matrix(), atol=1e-12)
    np.testing.assert_allclose((S * S.pose.inv()).scale, S.scale)
    with pytest.raises(OptionError, match="scale"):
        Similarity(-1.0, gv.Rotor.identity(), np.zeros(3))
