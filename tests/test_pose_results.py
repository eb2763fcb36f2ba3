"""Results expose gavision.Pose / Similarity, and init= accepts them."""

from __future__ import annotations

import numpy as np

import gavision as gv
from data_synth import make_3d3d, make_absolute_pose


def test_rigid_estimate_pose_and_similarity_apply_like_the_estimate():
    p = make_3d3d(3, 20, scale_range=(0.5, 2.0), seed=1)
    est = gv.estimate_rigid(p.src, p.dst, scale=True)
    sim = est.similarity
    # Pose / Similarity broadcast like Rotor.apply: one transform per point batch row
    np.testing.assert_allclose(sim.apply(p.src.transpose(1, 0, 2)).transpose(1, 0, 2),
                               est.apply(p.src), atol=1e-12)
    pose = est.pose
    np.testing.assert_allclose(pose.translation, est.translation)
    np.testing.assert_allclose(pose.rotor.components, est.rotor.components)


def test_refine_rigid_accepts_pose_and_similarity_init():
    p = make_3d3d(2, 30, noise=0.01, seed=2)
    est = gv.estimate_rigid(p.src, p.dst)
    a = gv.refine_rigid(p.src, p.dst, init=est)
    b = gv.refine_rigid(p.src, p.dst, init=est.pose)
    c = gv.refine_rigid(p.src, p.dst, init=est.similarity)
    for r in (b, c):
        np.testing.assert_allclose(r.rotor.components, a.rotor.components, atol=1e-12)
        np.testing.assert_allclose(r.translation, a.translation, atol=1e-12)


def test_absolute_pose_cam_from_world_and_pose_init():
    p = make_absolute_pose(2, 30, pixel_noise=0.5, seed=3)
    est = gv.estimate_absolute_pose(p.points2d, p.points3d, p.K)
    cfw = est.cam_from_world
    assert isinstance(cfw, gv.Pose)
    xc = cfw.apply(p.points3d.transpose(1, 0, 2)).transpose(1, 0, 2)
    np.testing.assert_allclose(xc, (np.einsum("bij,bnj->bni", est.rotor.as_matrix(), p.points3d)
                                + est.translation[:, None, :]), atol=1e-9)
    r1 = gv.refine_absolute_pose(p.points2d, p.points3d, p.K, init=est)
    r2 = gv.refine_absolute_pose(p.points2d, p.points3d, p.K, init=est.pose)
    np.testing.assert_allclose(r2.rotor.components, r1.rotor.components, atol=1e-12)
    # an OpenCV (3, 1) tvec column is accepted for a single problem
    r3 = gv.refine_absolute_pose(p.points2d[0], p.points3d[0], p.K,
                                 init=(est.rotor[0], est.translation[0].reshape(3, 1)))
    np.testing.assert_allclose(r3.translation, r1.translation[0], atol=1e-9)
