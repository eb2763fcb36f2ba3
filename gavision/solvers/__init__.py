"""Solvers, one a file, each stating its equation and paper in its header.

* :mod:`gavision.solvers.rigid`: rotor / rigid / similarity from 3D-3D
  correspondences (reciprocal frame, three-point minimal solver, QCP least
  squares with an ``eigh`` reference path);
* :mod:`gavision.solvers.p3p`: minimal absolute pose;
* :mod:`gavision.solvers.pnp`: non-minimal absolute pose;
* :mod:`gavision.solvers.p4pf`: minimal absolute pose with an unknown focal length.

Solvers take validated arrays, do no RANSAC and raise only on structural
misuse; entry points with full validation live in :mod:`gavision.registration`
and :mod:`gavision.absolute_pose`. Submodules are imported on demand.
"""

__all__ = ["p3p", "pnp", "rigid"]
