"""data_synth: determinism, ground truth against independent oracles (scipy, OpenCV),
configuration properties, outlier counts, file round trip and the command line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import data_synth
from data_synth import AbsolutePoseProblems, Correspondence3DProblems, make_3d3d, make_absolute_pose
from data_synth.__main__ import main
from gavision.errors import OptionError
from gavision.rotor import Rotor


def scipy_rotation(rotor: np.ndarray) -> Rotation:
    """Rotor (s, b23, b31, b12) -> scipy rotation via the Hamilton quaternion (s, -b)."""
    return Rotation.from_quat(np.concatenate([-rotor[..., 1:], rotor[..., :1]], axis=-1))


def array_fields(d):
    return {n: getattr(d, n) for n in d._ARRAYS}


# ------------------------------------------------------------------------------ 3D-3D
@pytest.mark.parametrize("configuration", data_synth.CONFIGURATIONS)
def test_3d3d_deterministic(configuration):
    kw = {
        "noise": 0.01,
        "outlier_ratio": 0.3,
        "scale_range": (0.5, 2.0),
        "configuration": configuration,
    }
    a = make_3d3d(7, 20, seed=3, **kw)
    b = make_3d3d(7, 20, seed=3, **kw)
    c = make_3d3d(7, 20, seed=4, **kw)
    for name, arr in array_fields(a).items():
        np.testing.assert_array_equal(arr, getattr(b, name), err_msg=name)
    assert not np.array_equal(a.dst, c.dst)
    assert not np.array_equal(a.rotor, c.rotor)


@pytest.mark.parametrize("configuration", data_synth.CONFIGURATIONS)
def test_3d3d_ground_truth_matches_scipy(configuration):
    d = make_3d3d(50, 30, configuration=configuration, scale_range=(0.5, 3.0), seed=1)
    assert d.src.shape == d.dst.shape == (50, 30, 3)
    assert d.rotor.shape == (50, 4) and d.translation.shape == (50, 3) and d.scale.shape == (50,)
    np.testing.assert_allclose(np.linalg.norm(d.rotor, axis=-1), 1.0, atol=1e-15)
    rot = scipy_rotation(d.rotor)
    expected = (
        d.scale[:, None, None] * np.stack([rot[i].apply(d.src[i]) for i in range(len(d))])
        + d.translation[:, None, :]
    )
    mag = 1.0 + np.abs(expected)
    assert np.max(np.abs(d.dst - expected) / mag) < 1e-12
    np.testing.assert_allclose(d.transform(d.src), d.dst, rtol=1e-13, atol=1e-12)
    rotor = d.as_rotor()
    assert rotor.shape == (50,)
    via_rotor = d.scale[:, None, None] * Rotor(rotor.components[:, None, :]).apply(d.src)
    np.testing.assert_allclose(via_rotor + d.translation[:, None, :], d.dst, rtol=1e-13, atol=1e-12)
    assert np.all((d.scale >= 0.5) & (d.scale <= 3.0)) and np.ptp(d.scale) > 0


def test_3d3d_noise_level():
    clean = make_3d3d(200, 100, seed=5)
    noisy = make_3d3d(200, 100, noise=0.05, seed=5)
    resid = noisy.dst - noisy.transform(noisy.src)
    # same rotors/points: noise is drawn after the geometry
    np.testing.assert_array_equal(clean.src, noisy.src)
    assert abs(resid.std() - 0.05) < 0.002
    assert abs(resid.mean()) < 0.002


def test_3d3d_configurations():
    col = make_3d3d(20, 15, configuration="collinear", seed=0)
    cop = make_3d3d(20, 15, configuration="coplanar", seed=0)
    rnd = make_3d3d(20, 15, configuration="random", seed=0)

    def rank(x, tol=1e-9):
        c = x - x.mean(axis=1, keepdims=True)
        s = np.linalg.svd(c, compute_uv=False)
        return np.sum(s > tol * s[:, :1], axis=-1)

    assert np.all(rank(col.src) == 1)
    assert np.all(rank(cop.src) == 2)
    assert np.all(rank(rnd.src) == 3)
    # coplanar: even problems' planes pass through the origin, odd ones do not
    _, _, vt = np.linalg.svd(cop.src - cop.src.mean(axis=1, keepdims=True))
    normal = vt[:, 2]
    offset = np.abs(np.einsum("pnk,pk->pn", cop.src, normal)).max(axis=1)
    assert np.all(offset[0::2] < 1e-12) and np.all(offset[1::2] > 0.4)
    assert np.all(make_3d3d(4, 5, configuration="coplanar", through_origin=False).src.any())
    allo = make_3d3d(4, 5, configuration="coplanar", through_origin=True, seed=2)
    _, _, vt = np.linalg.svd(allo.src - allo.src.mean(axis=1, keepdims=True))
    assert np.abs(np.einsum("pnk,pk->pn", allo.src, vt[:, 2])).max() < 1e-12


def test_3d3d_pi_configurations():
    ex = make_3d3d(100, 5, configuration="exact_pi", seed=0)
    assert np.all(ex.rotor[:, 0] == 0.0)
    np.testing.assert_allclose(scipy_rotation(ex.rotor).magnitude(), np.pi, atol=1e-15)
    near = make_3d3d(1000, 5, configuration="near_pi", seed=0)
    delta = np.pi - scipy_rotation(near.rotor).magnitude()
    # scipy's magnitude is accurate here; 2 atan2 of the rotor too
    delta2 = np.pi - near.angle
    assert np.all(delta2 > 0.9e-6) and np.all(delta2 < 1.01e-3)
    np.testing.assert_allclose(delta, delta2, rtol=1e-6, atol=1e-12)
    # log-uniform: every decade populated
    decades = np.floor(np.log10(delta2))
    assert set(decades.astype(int).tolist()) >= {-6, -5, -4}


def test_3d3d_large_offset():
    d = make_3d3d(30, 10, configuration="large_offset", seed=0)
    centre = np.linalg.norm(d.src.mean(axis=1), axis=-1)
    assert np.all(np.abs(centre - 1e6) < 10)
    assert np.median(np.linalg.norm(d.translation, axis=-1)) > 1e5
    spread = np.ptp(d.src, axis=1)
    assert np.all(spread < 2.0 + 1e-6) and np.all(spread > 0.5)


@pytest.mark.parametrize(
    "ratio,n", [(0.0, 10), (0.25, 10), (0.35, 10), (0.5, 7), (1.0, 9), (0.05, 10)]
)
def test_3d3d_outlier_count(ratio, n):
    d = make_3d3d(40, n, outlier_ratio=ratio, seed=9)
    expected = int(np.floor(ratio * n + 0.5))
    np.testing.assert_array_equal((~d.inlier_mask).sum(axis=1), expected)
    clean = d.transform(d.src)
    err = np.linalg.norm(d.dst - clean, axis=-1)
    assert np.all(err[d.inlier_mask] < 1e-12)
    if expected:
        # outliers are far from their true positions (almost surely), and inside the box
        assert np.median(err[~d.inlier_mask]) > 0.1
        lo, hi = clean.min(axis=1), clean.max(axis=1)
        c, h = (lo + hi) / 2, (hi - lo) / 2
        h = 1.5 * np.maximum(h, 0.1 * h.max(axis=-1, keepdims=True))
        rel = np.abs(d.dst - c[:, None]) <= h[:, None] + 1e-12
        assert np.all(rel[~d.inlier_mask])
    # different problems have different outlier positions
    if 0 < expected < n:
        assert len({tuple(r) for r in d.inlier_mask}) > 1


def test_3d3d_dtype_and_subset():
    d = make_3d3d(6, 8, dtype=np.float32, seed=0)
    assert d.src.dtype == np.float32 and d.dst.dtype == np.float32 and d.rotor.dtype == np.float64
    s = d.subset(2)
    assert len(s) == 1 and s.num_points == 8
    np.testing.assert_array_equal(s.dst[0], d.dst[2])
    s2 = d.subset(slice(1, 4))
    np.testing.assert_array_equal(s2.rotor, d.rotor[1:4])


def test_3d3d_errors():
    with pytest.raises(OptionError, match="configuration"):
        make_3d3d(2, 5, configuration="spiral")
    with pytest.raises(OptionError, match="outlier_ratio"):
        make_3d3d(2, 5, outlier_ratio=1.5)
    with pytest.raises(OptionError, match="num_points"):
        make_3d3d(2, 2, configuration="coplanar")
    with pytest.raises(OptionError, match="scale_range"):
        make_3d3d(2, 5, scale_range=(2.0, 1.0))
    with pytest.raises(OptionError, match="noise"):
        make_3d3d(2, 5, noise=-1.0)
    with pytest.raises(OptionError, match="num_problems"):
        make_3d3d(0, 5)


def test_3d3d_save_load_round_trip(tmp_path):
    d = make_3d3d(
        5,
        12,
        noise=0.1,
        outlier_ratio=0.2,
        configuration="coplanar",
        seed=11,
        scale_range=(1.0, 2.0),
        dtype=np.float32,
    )
    path = tmp_path / "d.npz"
    d.save(path)
    e = Correspondence3DProblems.load(path)
    for name, arr in array_fields(d).items():
        got = getattr(e, name)
        assert got.dtype == arr.dtype, name
        np.testing.assert_array_equal(got, arr, err_msg=name)
    assert d._meta() == e._meta()
    assert isinstance(data_synth.load(path), Correspondence3DProblems)
    with pytest.raises(ValueError, match="absolute_pose"):
        make_absolute_pose(2, 5).save(tmp_path / "p.npz")
        Correspondence3DProblems.load(tmp_path / "p.npz")


# ------------------------------------------------------------------------------ PnP
DIST = np.array([-0.3, 0.1, 1e-3, -5e-4, -0.02])


def cv2_project(d: AbsolutePoseProblems) -> np.ndarray:
    """Independent oracle: cv2.projectPoints with the scipy rotation vector, per problem."""
    rvecs = scipy_rotation(d.rotor).as_rotvec()
    out = []
    for i in range(len(d)):
        p, _ = cv2.projectPoints(
            np.ascontiguousarray(d.points3d[i]),
            rvecs[i],
            np.ascontiguousarray(d.translation[i]),
            d.K,
            d.dist,
        )
        out.append(p[:, 0])
    return np.stack(out)


@pytest.mark.parametrize("planar", [False, True])
@pytest.mark.parametrize("dist", [None, DIST, np.r_[DIST, 0.01, 0.002, 0.001]])
def test_pnp_ground_truth_matches_opencv(planar, dist):
    d = make_absolute_pose(
        20, 40, dist=dist, planar=planar, image_size=(640, 480), fx=500, fy=520, seed=2
    )
    assert d.points2d.shape == (20, 40, 2) and d.points3d.shape == (20, 40, 3)
    np.testing.assert_allclose(d.K, [[500, 0, 320], [0, 520, 240], [0, 0, 1]])
    ref = cv2_project(d)
    np.testing.assert_allclose(d.points2d, ref, atol=1e-8)
    # pixels inside the image, depths in range
    w, h = d.image_size
    # sampled uniform in the image; projection reproduces them up to the undistortion tolerance
    assert np.all((d.points2d > -1e-6) & (d.points2d < np.array([w, h]) + 1e-6))
    z = d.points_in_cam[..., 2]
    if planar:
        assert np.all(d.points3d[..., 2] == 0.0)
        assert np.all(z > 0)
    else:
        assert np.all((z >= 2.0 - 1e-9) & (z <= 10.0 + 1e-9))
    # pixels uniform over the image: each quadrant populated
    q = (d.points2d[..., 0] > w / 2) * 2 + (d.points2d[..., 1] > h / 2)
    assert set(np.unique(q)) == {0, 1, 2, 3}


def test_pnp_deterministic():
    kw = {"dist": DIST, "pixel_noise": 0.5, "outlier_ratio": 0.2, "behind_camera_ratio": 0.1}
    a, b, c = (make_absolute_pose(6, 30, seed=s, **kw) for s in (1, 1, 2))
    for name, arr in array_fields(a).items():
        np.testing.assert_array_equal(arr, getattr(b, name), err_msg=name)
    assert not np.array_equal(a.points2d, c.points2d)


def test_pnp_outliers_noise_behind():
    d = make_absolute_pose(50, 20, outlier_ratio=0.25, behind_camera_ratio=0.15, seed=4)
    np.testing.assert_array_equal((~d.inlier_mask).sum(1), 5)
    np.testing.assert_array_equal((~d.in_front_mask).sum(1), 3)
    assert not np.any(~d.inlier_mask & ~d.in_front_mask)
    z = d.points_in_cam[..., 2]
    assert np.all(z[~d.in_front_mask] < 0) and np.all(z[d.in_front_mask] > 0)
    ref = cv2_project(d)  # OpenCV divides by z as well
    err = np.linalg.norm(d.points2d - ref, axis=-1)
    assert np.all(err[d.inlier_mask] < 1e-8)
    assert np.median(err[~d.inlier_mask]) > 5.0
    noisy = make_absolute_pose(200, 50, pixel_noise=0.7, seed=4)
    r = noisy.points2d - cv2_project(noisy)
    assert abs(r.std() - 0.7) < 0.02


def test_pnp_save_load_and_camera(tmp_path):
    d = make_absolute_pose(
        4, 9, dist=np.r_[DIST, 0.01, 0.0, 0.0], planar=True, outlier_ratio=0.3, seed=8
    )
    d.save(tmp_path / "p.npz")
    e = AbsolutePoseProblems.load(tmp_path / "p.npz")
    for name in d._ARRAYS + ("K", "dist"):
        np.testing.assert_array_equal(getattr(e, name), getattr(d, name), err_msg=name)
    assert e._meta() == d._meta() and e.image_size == (640, 480)
    assert d.camera.dist.shape == (8,) and d.camera.width == 640
    assert isinstance(data_synth.load(tmp_path / "p.npz"), AbsolutePoseProblems)
    s = d.subset(np.array([True, False, True, False]))
    assert len(s) == 2


def test_pnp_errors():
    with pytest.raises(OptionError, match="behind_camera_ratio"):
        make_absolute_pose(2, 10, outlier_ratio=0.6, behind_camera_ratio=0.5)
    with pytest.raises(OptionError, match="depth_range"):
        make_absolute_pose(2, 10, depth_range=(0.0, 1.0))
    with pytest.raises(ValueError, match="dist"):
        make_absolute_pose(2, 10, dist=[0.1, 0.2, 0.3])


# ------------------------------------------------------------------------------ CLI
def test_cli_main_writes_loadable_files(tmp_path, capsys):
    out = tmp_path / "a.npz"
    assert (
        main(
            [
                "3d3d",
                "--num-problems",
                "10",
                "--num-points",
                "50",
                "--noise",
                "0.01",
                "--configuration",
                "near_pi",
                "--seed",
                "3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    d = data_synth.load(out)
    ref = make_3d3d(10, 50, noise=0.01, configuration="near_pi", seed=3)
    np.testing.assert_array_equal(d.dst, ref.dst)
    out2 = tmp_path / "b.npz"
    assert (
        main(
            [
                "pnp",
                "--num-problems",
                "3",
                "--num-points",
                "12",
                "--dist",
                "-0.1",
                "0.01",
                "0",
                "0",
                "--planar",
                "--outlier-ratio",
                "0.25",
                "--out",
                str(out2),
            ]
        )
        == 0
    )
    p = data_synth.load(out2)
    assert p.planar and p.dist.shape == (5,) and (~p.inlier_mask).sum() == 9
    assert main(["info", str(out2)]) == 0
    assert "AbsolutePoseProblems" in capsys.readouterr().out


# the repository root, so ``-m data_synth`` resolves even if the editable install predates it
REPO_ROOT = str(Path(__file__).resolve().parents[1])


def test_cli_subprocess_help_and_write(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "data_synth", "--help"],
        capture_output=True,
        text=True,
        check=False,
        cwd=REPO_ROOT,
    )
    assert r.returncode == 0 and "3d3d" in r.stdout and "pnp" in r.stdout
    out = tmp_path / "c.npz"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "data_synth",
            "3d3d",
            "--num-problems",
            "4",
            "--num-points",
            "6",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=False,
        cwd=REPO_ROOT,
    )
    assert r.returncode == 0, r.stderr
    assert len(data_synth.load(out)) == 4


def test_random_rotors_uniform_on_so3():
    from scipy import stats

    d = make_3d3d(4000, 1, seed=21)
    assert np.all(d.rotor[:, 0] >= 0)
    # E[R] = 0 for the Haar measure; angle CDF (x - sin x) / pi
    assert np.abs(d.rotation_matrix.mean(axis=0)).max() < 0.05
    cdf = lambda x: (x - np.sin(x)) / np.pi
    assert stats.kstest(d.angle, cdf).pvalue > 1e-3
    np.testing.assert_allclose(d.angle, scipy_rotation(d.rotor).magnitude(), atol=1e-12)
