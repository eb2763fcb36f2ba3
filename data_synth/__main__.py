"""Command line: ``python -m data_synth {3d3d,pnp,info} ...`` (see ``--help``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from .problems import CONFIGURATIONS, load, make_3d3d, make_absolute_pose


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m data_synth",
        description="Write seeded synthetic pose problems with ground truth to an .npz file.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    a = sub.add_parser("3d3d", help="3D-3D correspondences dst = s R src R~ + t + noise")
    a.add_argument("--num-problems", type=int, required=True)
    a.add_argument("--num-points", type=int, required=True)
    a.add_argument("--noise", type=float, default=0.0, help="gaussian sigma on dst (world units)")
    a.add_argument("--outlier-ratio", type=float, default=0.0)
    a.add_argument("--scale-range", type=float, nargs=2, default=(1.0, 1.0), metavar=("LO", "HI"))
    a.add_argument("--configuration", choices=CONFIGURATIONS, default="random")
    a.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--out", required=True, help="output .npz path")

    p = sub.add_parser("pnp", help="absolute pose (2D-3D) problems, cam_from_world")
    p.add_argument("--num-problems", type=int, required=True)
    p.add_argument("--num-points", type=int, required=True)
    p.add_argument("--fx", type=float, default=800.0)
    p.add_argument("--fy", type=float, default=800.0)
    p.add_argument("--cx", type=float, default=None, help="default: image centre")
    p.add_argument("--cy", type=float, default=None, help="default: image centre")
    p.add_argument("--image-size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
    p.add_argument(
        "--dist",
        type=float,
        nargs="+",
        default=None,
        help="OpenCV coefficients k1 k2 p1 p2 [k3 [k4 k5 k6]]",
    )
    p.add_argument(
        "--depth-range", type=float, nargs=2, default=(2.0, 10.0), metavar=("NEAR", "FAR")
    )
    p.add_argument("--pixel-noise", type=float, default=0.0, help="gaussian sigma (pixels)")
    p.add_argument("--outlier-ratio", type=float, default=0.0)
    p.add_argument("--behind-camera-ratio", type=float, default=0.0)
    p.add_argument("--planar", action="store_true", help="world points on the plane z = 0")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output .npz path")

    i = sub.add_parser("info", help="describe a dataset file")
    i.add_argument("path")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "3d3d":
        data = make_3d3d(
            args.num_problems,
            args.num_points,
            noise=args.noise,
            outlier_ratio=args.outlier_ratio,
            scale_range=tuple(args.scale_range),
            configuration=args.configuration,
            seed=args.seed,
            dtype=np.dtype(args.dtype),
        )
    elif args.command == "pnp":
        data = make_absolute_pose(
            args.num_problems,
            args.num_points,
            fx=args.fx,
            fy=args.fy,
            cx=args.cx,
            cy=args.cy,
            image_size=tuple(args.image_size),
            dist=args.dist,
            depth_range=tuple(args.depth_range),
            pixel_noise=args.pixel_noise,
            outlier_ratio=args.outlier_ratio,
            planar=args.planar,
            behind_camera_ratio=args.behind_camera_ratio,
            seed=args.seed,
        )
    else:
        data = load(args.path)
        print(f"{type(data).__name__}: {len(data)} problems x {data.num_points} points")
        for key, value in data._meta().items():
            print(f"  {key} = {value}")
        return 0
    data.save(args.out)
    print(
        f"wrote {args.out}: {type(data).__name__}, {len(data)} problems x {data.num_points} points"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
