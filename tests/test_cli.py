"""The ``gavision`` command line: ``solve`` round-trips data_synth files (NPZ) and the JSON
and CSV layouts against the Python API; malformed files give line/column errors; nothing
draws progress redraws when stderr is not a terminal (``solve`` and ``bench``)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import gavision as gv
from gavision.cli import main

try:
    from data_synth import load
except ImportError:  # pragma: no cover
    from data_synth.problems import load


def synth(tmp_path, *args) -> str:
    out = tmp_path / f"d{len(list(tmp_path.iterdir()))}.npz"
    subprocess.run([sys.executable, "-m", "data_synth", *args, "--out", str(out)], check=True,
                   capture_output=True)
    return str(out)


def solve_json(capsys, *argv) -> dict:
    assert main(["solve", *argv]) == 0
    out = capsys.readouterr().out
    return json.loads(out)


def rotor_err(comps, gt) -> np.ndarray:
    return 1.0 - np.abs(np.sum(np.asarray(comps) * gt, axis=-1))


def test_pnp_round_trip_from_data_synth(tmp_path, capsys):
    path = synth(tmp_path, "pnp", "--num-problems", "6", "--num-points", "40", "--dist",
                 "-0.2", "0.05", "0.001", "0", "0.01", "--pixel-noise", "0.2", "--seed", "3")
    d = np.load(path)
    res = solve_json(capsys, path, "--batch")
    assert res["kind"] == "pnp" and res["num_problems"] == 6
    comps = np.array([p["rotor"] for p in res["problems"]])
    assert all(p["success"] and p["status"] == "OK" for p in res["problems"])
    assert np.max(rotor_err(comps, d["rotor"])) < 1e-5
    t = np.array([p["translation"] for p in res["problems"]])
    np.testing.assert_allclose(t, d["translation"], atol=0.05)
    # the same numbers as the Python API
    est = gv.estimate_absolute_pose(d["points2d"], d["points3d"], gv.Camera.from_matrix(d["K"], d["dist"]))
    np.testing.assert_allclose(comps, np.asarray(est.rotor.components), atol=1e-12)


def test_pnp_ransac_round_trip_with_outliers_and_csv_output(tmp_path, capsys):
    path = synth(tmp_path, "pnp", "--num-problems", "4", "--num-points", "60", "--outlier-ratio",
                 "0.3", "--pixel-noise", "0.3", "--seed", "5")
    d = np.load(path)
    out = tmp_path / "poses.csv"
    assert main(["solve", path, "--batch", "--ransac", "--threshold", "3", "-o", str(out)]) == 0
    lines = out.read_text().splitlines()
    header = lines[0].split(",")
    assert header[:3] == ["problem", "success", "status"] and len(lines) == 5
    rows = [dict(zip(header, ln.split(","))) for ln in lines[1:]]
    q = np.array([[float(r[k]) for k in ("qw", "qx", "qy", "qz")] for r in rows])
    gt_q = gv.Rotor(d["rotor"]).as_quat(scalar_first=True)
    assert np.max(1.0 - np.abs(np.sum(q * gt_q, -1))) < 1e-5
    masks = np.array([[c == "1" for c in r["inliers"]] for r in rows])
    assert masks.shape == d["inlier_mask"].shape
    assert np.mean(masks == d["inlier_mask"]) > 0.97
    assert all(r["success"] == "1" for r in rows)


def test_rigid_round_trip_with_scale(tmp_path, capsys):
    path = synth(tmp_path, "3d3d", "--num-problems", "5", "--num-points", "20", "--scale-range",
                 "0.5", "2", "--seed", "1")
    d = np.load(path)
    res = solve_json(capsys, path, "--batch", "--scale")
    comps = np.array([p["rotor"] for p in res["problems"]])
    assert np.max(rotor_err(comps, d["rotor"])) < 1e-12
    np.testing.assert_allclose([p["scale"] for p in res["problems"]], d["scale"], rtol=1e-12)
    np.testing.assert_allclose([p["translation"] for p in res["problems"]], d["translation"],
                               atol=1e-10)
    assert load(path).num_points == 20


def test_json_ragged_batch_and_csv_problem_column(tmp_path, capsys, rng):
    K = [[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]]
    items, rows = [], ["problem,u,v,x,y,z"]
    gts = []
    for i, n in enumerate((8, 15, 30)):
        X = rng.uniform(-1, 1, (n, 3)) + [0, 0, 5]
        R = gv.Rotor.from_rotvec(rng.normal(0, 0.2, 3))
        xc = R.apply(X) + [0.1, 0.0, 0.2]
        u = xc[:, :2] / xc[:, 2:] * 800 + [320, 240]
        items.append({"points2d": u.tolist(), "points3d": X.tolist(), "K": K})
        rows += [f"{i},{a},{b},{x},{y},{z}" for (a, b), (x, y, z) in zip(u, X)]
        gts.append(np.asarray(R.components))
    (tmp_path / "p.json").write_text(json.dumps(items))
    res = solve_json(capsys, str(tmp_path / "p.json"), "--batch")
    assert [len(p["inliers"]) for p in res["problems"]] == [8, 15, 30]
    for p, gt in zip(res["problems"], gts):
        assert p["success"] and rotor_err(p["rotor"], gt) < 1e-12
    (tmp_path / "p.csv").write_text("\n".join(rows) + "\n")
    res2 = solve_json(capsys, str(tmp_path / "p.csv"), "--batch", "--K", "800", "800", "320", "240")
    for a, b in zip(res["problems"], res2["problems"]):
        np.testing.assert_allclose(a["rotor"], b["rotor"], atol=1e-12)
    # one problem: a JSON object with a PoseLib camera dict instead of K
    one = dict(items[2])
    one.pop("K")
    one["camera"] = {"model": "PINHOLE", "width": 640, "height": 480, "params": [800, 800, 320, 240]}
    (tmp_path / "one.json").write_text(json.dumps(one))
    res3 = solve_json(capsys, str(tmp_path / "one.json"))
    np.testing.assert_allclose(res3["problems"][0]["rotor"], res["problems"][2]["rotor"], atol=1e-12)


def test_nonfinite_rows_are_outliers_under_ransac(tmp_path, capsys, rng):
    X = rng.uniform(-1, 1, (40, 3)) + [0, 0, 5]
    u = X[:, :2] / X[:, 2:] * 800 + [320, 240]
    X[3, 2] = np.inf
    np.savez(tmp_path / "p.npz", points2d=u, points3d=X, K=np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]]))
    res = solve_json(capsys, str(tmp_path / "p.npz"), "--ransac")
    p = res["problems"][0]
    assert p["success"] and p["num_inliers"] == 39 and p["inliers"][3] is False
    assert len(p["inliers"]) == 40
    # without RANSAC nothing is dropped: the problem fails alone, naming the array and row
    assert main(["solve", str(tmp_path / "p.npz")]) == 0
    cap = capsys.readouterr()
    rec = json.loads(cap.out)["problems"][0]
    assert not rec["success"] and rec["status"] == "NON_FINITE"
    assert "'points3d' row 3 is not finite" in rec["error"] and "p.npz" in rec["error"]
    assert "'points3d' row 3" in cap.err


@pytest.mark.parametrize(
    "name,text,expected",
    [
        ("bad.csv", "u,v,x,y,z\n1,2,3,4,5\n1,oops,3,4,5\n", r"bad.csv: line 3, column 2 \('v'\)"),
        ("short.csv", "u,v,x,y,z\n1,2,3,4\n", "line 2: expected 5 columns, got 4"),
        ("hdr.csv", "a,b,c\n1,2,3\n", "line 1: header needs columns"),
        ("bad.json", '{"points2d": [[1, 2],\n  [3, 4]],\n "points3d": [1, 2,, 3]}',
         "bad.json: line 3, column 20"),
        ("keys.json", '{"pts": []}', "expected arrays 'points2d' and 'points3d'"),
        ("shape.json", '{"points2d": [[1, 2, 3]], "points3d": [[1, 2, 3]], "K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}',
         "'points2d': expected a 2-D or 3-D array with last dimension 2, got shape \\(1, 3\\)"),
        ("nok.json", '{"points2d": [[1, 2], [3, 4], [5, 6], [7, 8]], "points3d": [[1, 2, 3], [4, 5, 6], [7, 8, 9], [1, 1, 1]]}',
         "intrinsics missing"),
        ("x.txt", "", "unknown format"),
    ],
)
def test_malformed_files_name_line_and_column(tmp_path, capsys, name, text, expected):
    import re

    (tmp_path / name).write_text(text)
    assert main(["solve", str(tmp_path / name)]) == 2
    err = capsys.readouterr().err
    assert re.search(expected, err), err
    assert err.count("\n") == 1  # one line, no traceback


def test_batch_hint_and_missing_file(tmp_path, capsys):
    path = synth(tmp_path, "3d3d", "--num-problems", "2", "--num-points", "10")
    assert main(["solve", path]) == 2
    assert "pass --batch" in capsys.readouterr().err
    assert main(["solve", str(tmp_path / "nope.npz")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["solve", path, "--batch", "--ransac"]) == 2
    assert "--threshold" in capsys.readouterr().err


def test_no_carriage_returns_when_not_a_terminal(tmp_path, capsys):
    path = synth(tmp_path, "3d3d", "--num-problems", "3000", "--num-points", "6")
    assert main(["solve", path, "--batch", "-o", str(tmp_path / "o.json")]) == 0
    assert "\r" not in capsys.readouterr().err
    out = tmp_path / "bench"
    assert main(["bench", "--only", "real", "--tiny", "--out", str(out), "--quiet",
                 "--no-plots"]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err
    # the real-photo suite ran every library on the photos
    res = json.loads((out / "results.json").read_text())
    libs = {r["library"] for r in res["records"]}
    assert {"gavision", "opencv", "pycolmap", "poselib"} <= libs, (libs, res["skipped"])
    cases = {r["case"] for r in res["records"]}
    assert {"chessboard left01", "chessboard+25% outliers left01", "box"} <= cases
    ref = [r for r in res["records"] if r["case"] == "chessboard left01"
           and r["method"] == "cv.solvePnPRansac"][0]
    assert ref["accuracy"]["rot_err_deg_median"] < 1e-4
    assert ref["accuracy"]["reprojection_rmse_px"] < 0.5


# ---- issue 21, point 7 -------------------------------------------------------------------------
def _board_csv(tmp_path, bad_line_value=None):
    """Three problems of the first chessboard photo's corners (real data) as CSV."""
    cv2 = pytest.importorskip("cv2")
    from pathlib import Path

    img = cv2.imread(str(Path(__file__).resolve().parents[1] / "examples/data/left01.jpg"), 0)
    found, c = cv2.findChessboardCorners(img, (9, 6))
    c = c.reshape(-1, 2).astype(np.float64)
    objp = np.zeros((54, 3))
    objp[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 25.0
    lines = ["problem,u,v,x,y,z"]
    for p in range(3):
        for i in range(54):
            u = f"{c[i, 0]}"
            if p == 1 and i == 10 and bad_line_value is not None:
                u = bad_line_value
            lines.append(f"{p},{u},{c[i, 1]},{objp[i, 0]},{objp[i, 1]},{objp[i, 2]}")
    path = tmp_path / "board.csv"
    path.write_text("\n".join(lines) + "\n")
    return str(path), c, objp


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "NaN"])
def test_non_finite_csv_value_fails_that_problem_alone_naming_file_line(tmp_path, capsys, value):
    path, c, objp = _board_csv(tmp_path, value)
    K = ["--K", "536", "536", "342", "235"]
    assert main(["solve", path, "--batch", *K]) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)["problems"]
    assert [p["success"] for p in res] == [True, False, True]
    assert res[1]["status"] == "NON_FINITE"
    # line 1 is the header, problem 1 starts on line 56; its row 10 is line 66
    assert f"board.csv: line 66, column 2 ('u'): '{value}' is not finite" in res[1]["error"]
    assert "line 66" in cap.err and "problem 1" in cap.err
    assert res[0]["rotor"] == res[2]["rotor"]  # the good problems are untouched
    # with --ransac that row is an outlier instead
    assert main(["solve", path, "--batch", "--ransac", *K]) == 0
    res = json.loads(capsys.readouterr().out)["problems"]
    assert all(p["success"] for p in res) and res[1]["inliers"][10] is False


def test_output_into_a_missing_directory_is_a_one_line_error(tmp_path, capsys):
    path, _, _ = _board_csv(tmp_path)
    out = tmp_path / "missing_dir" / "out.json"
    assert main(["solve", path, "--batch", "--K", "536", "536", "342", "235", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing_dir" in err and "Traceback" not in err
    assert main(["solve", path, "--batch", "--K", "536", "536", "342", "235", "-o",
                 str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    # as a subprocess: exit status 2, no traceback
    proc = subprocess.run([sys.executable, "-m", "gavision.cli", "solve", path, "--batch",
                           "--K", "536", "536", "342", "235", "-o", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_npz_in_opencvs_layout_is_one_problem(tmp_path, capsys):
    cv2 = pytest.importorskip("cv2")
    path, c, objp = _board_csv(tmp_path)
    K = np.array([[536.0, 0, 342], [0, 536.0, 235], [0, 0, 1]])
    for u, X in ((c.reshape(-1, 1, 2), objp.reshape(-1, 1, 3)), (c.reshape(1, -1, 2), objp),
                 (c.reshape(-1, 1, 2).astype(np.float32), objp.astype(np.float32))):
        np.savez(tmp_path / "cv.npz", points2d=u, points3d=X, K=K)
        res = solve_json(capsys, str(tmp_path / "cv.npz"))
        assert res["num_problems"] == 1 and res["problems"][0]["success"]
        ok, r, t = cv2.solvePnP(objp, c, K, None)
        # the CLI minimises gavision's default Cauchy loss, OpenCV the l2: 1e-5 apart
        np.testing.assert_allclose(res["problems"][0]["translation"], t[:, 0], rtol=1e-5)
    # a real batch still needs --batch, with a hint that says so
    np.savez(tmp_path / "b.npz", points2d=np.stack([c, c]), points3d=np.stack([objp, objp]), K=K)
    assert main(["solve", str(tmp_path / "b.npz")]) == 2
    assert "pass --batch" in capsys.readouterr().err
