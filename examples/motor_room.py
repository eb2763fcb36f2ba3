"""Register two synthetic scans of a corridor-like room with one motor fitted to planes,
lines and points.

Two depth scans see overlapping parts of the same 12 m long room (x in [0, 7.5] and
[4.5, 12]) from poses 35 degrees and 2 m apart; they sample *different* surface points, so
there are no exact point correspondences. Point-to-point ICP from the identity (nearest
neighbours + the least-squares rigid fit, iterated) is pulled by the parts that only one
scan sees and converges to a wrong alignment.

What a structured-scene pipeline has instead: the four long surfaces both scans see
(floor, ceiling, side walls; planes fitted to each labelled surface), the four edges where
they meet (lines, from pairs of fitted planes) and a few recognisable feature points in the
overlap (three noisy markers). Planes and lines alone are all parallel to the corridor and
leave the slide along it free: ``estimate_motor`` says so (status DEGENERATE). One
``gavision.estimate_motor`` call over planes, lines and markers gives the motion; a
point-to-plane ICP step (``gavision.refine_rigid(..., dst_normals=...)``) then polishes it
on the raw points.

Run: ``PYTHONPATH=. python examples/motor_room.py``
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

import gavision as gv
from gavision import Line, Motor, Rotor

ROOM = np.array([12.0, 4.0, 3.0])  # metres, box [0, 12] x [0, 4] x [0, 3]
# the six surfaces as (normal, offset): n . x = d, normals pointing into the room
FACES = [((1, 0, 0), 0.0), ((-1, 0, 0), -ROOM[0]), ((0, 1, 0), 0.0), ((0, -1, 0), -ROOM[1]),
         ((0, 0, 1), 0.0), ((0, 0, -1), -ROOM[2])]
SHARED = [2, 3, 4, 5]  # side walls, floor, ceiling: seen by both scans
# the long edges where floor / ceiling meet the side walls (all along x)
EDGES = [(4, 2), (4, 3), (5, 2), (5, 3)]
MARKERS = np.array([[5.0, 0.0, 1.5], [6.0, 4.0, 1.2], [7.0, 1.0, 0.0]])  # in the overlap
WINDOWS = ((0.0, 7.5), (4.5, 12.0))  # x range each scan sees


def sample_room(rng: np.random.Generator, per_face: int, noise: float,
                window: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Points on the surfaces within the x window (room frame), with surface labels."""
    pts, lab = [], []
    for k, (n, d) in enumerate(FACES):
        if k < 2 and not window[0] <= d / n[0] <= window[1]:
            continue  # an end wall outside the window
        u = rng.uniform(0, 1, size=(per_face, 3)) * ROOM
        u[:, 0] = rng.uniform(window[0], window[1], size=per_face)
        axis = int(np.argmax(np.abs(n)))
        u[:, axis] = d / n[axis]
        pts.append(u + noise * rng.normal(size=u.shape))
        lab.append(np.full(per_face, k))
    return np.concatenate(pts), np.concatenate(lab)


def fit_plane(x: np.ndarray, inward: np.ndarray) -> np.ndarray:
    """Least-squares plane (n, d) through points x, n oriented towards ``inward``."""
    c = x.mean(0)
    n = np.linalg.svd(x - c)[2][-1]
    n = n if n @ (inward - c) > 0 else -n
    return np.r_[n, n @ c]


def edge_line(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The line where planes p and q (n . x = d) meet, oriented along n_p x n_q."""
    d = np.cross(p[:3], q[:3])
    a = np.stack([p[:3], q[:3], d])
    x = np.linalg.solve(a, np.array([p[3], q[3], 0.0]))
    return Line.from_point_direction(x, d).components


def icp_point_to_point(src: np.ndarray, dst: np.ndarray, iterations: int = 40) -> Motor:
    tree = cKDTree(dst)
    M = Motor.identity()
    for _ in range(iterations):
        _, j = tree.query(M.apply(src))
        est = gv.estimate_rigid(src, dst[j])
        M = Motor.from_rotor_translation(est.rotor, est.translation)
    return M


def errors(M: Motor, truth: Motor) -> tuple[float, float]:
    rel = M.inv() * truth
    return float(np.degrees(rel.rotor.magnitude())), float(np.linalg.norm(M.translation - truth.translation))


def main(per_face: int = 400, seed: int = 0, verbose: bool = True) -> dict[str, tuple[float, float]]:
    rng = np.random.default_rng(seed)
    # scan A is taken in the room frame; scan B from a camera moved by `truth`^-1, so that
    # x_B = truth(x_A): the motion to estimate is B_from_A
    truth = Motor.from_rotor_translation(Rotor.from_rotvec(np.radians([3.0, -2.0, 35.0])), [2.0, -0.8, 0.1])
    a, la = sample_room(rng, per_face, 0.005, WINDOWS[0])
    b_room, lb = sample_room(rng, per_face, 0.005, WINDOWS[1])
    b = truth.apply(b_room)
    centre_a, centre_b = ROOM / 2, truth.apply(ROOM / 2)  # "inside the room" for each scan

    point_only = icp_point_to_point(a, b)

    planes_a = {k: fit_plane(a[la == k], centre_a) for k in SHARED}
    planes_b = {k: fit_plane(b[lb == k], centre_b) for k in SHARED}
    lines_a = np.stack([edge_line(planes_a[i], planes_a[j]) for i, j in EDGES])
    lines_b = np.stack([edge_line(planes_b[i], planes_b[j]) for i, j in EDGES])
    pa, pb = np.stack([planes_a[k] for k in SHARED]), np.stack([planes_b[k] for k in SHARED])
    structure_only = gv.estimate_motor(lines=(lines_a, lines_b), planes=(pa, pb))
    marks_a = MARKERS + 0.01 * rng.normal(size=MARKERS.shape)
    marks_b = truth.apply(MARKERS) + 0.01 * rng.normal(size=MARKERS.shape)
    est = gv.estimate_motor(points=(marks_a, marks_b), lines=(lines_a, lines_b), planes=(pa, pb))
    markers_only = gv.estimate_motor(points=(marks_a, marks_b))

    # point-to-plane ICP on the raw scans (normals of B from its fitted planes) cannot fix
    # the slide along the corridor either: the estimator reports it as (nearly) degenerate
    normals_b = np.stack([fit_plane(b[lb == k], centre_b)[:3] for k in range(6) if np.any(lb == k)])
    labels_b = np.searchsorted(np.unique(lb), lb)
    dist, j = cKDTree(b).query(est.motor.apply(a))
    keep = dist < 0.05
    alone = gv.refine_rigid(a[keep], b[j[keep]], init=est.motor, loss="huber", loss_scale=0.01,
                            dst_normals=normals_b[labels_b[j[keep]]])

    out = {"point-to-point ICP from identity": errors(point_only, truth),
           "planes + lines only (estimate_motor)": errors(structure_only.motor, truth),
           "3 markers only (estimate_motor)": errors(markers_only.motor, truth),
           "planes + lines + markers (estimate_motor)": errors(est.motor, truth)}
    if verbose:
        print(f"planes + lines only: status {gv.Status(int(structure_only.status)).name}, "
              f"conditioning {float(structure_only.conditioning):.1e} (the slide along the "
              "corridor is fixed only by the fitting noise)")
        print(f"planes + lines + markers: success {bool(est.success)}, conditioning "
              f"{float(est.conditioning):.2f}")
        print(f"point-to-plane ICP step on the overlap: status {gv.Status(int(alone.status)).name}, "
              f"conditioning {float(alone.conditioning):.1e}")
        for k, (deg, m) in out.items():
            print(f"{k:45s} rotation error {deg:8.4f} deg   translation error {m:8.4f} m")
    return out


if __name__ == "__main__":
    main()
