"""Static elastic rod (Kirchhoff rod under a constant couple) by the rotor equation.

The rod's material frame along the arclength lambda is a rotor R(lambda) (e1 = the
tangent, e2 and e3 the section's principal axes).  With a constant internal couple C
(a bivector, C = I m for the couple vector m, e.g. applied at the free end) and a
linear constitutive law with stiffness map II (diagonal in the material frame:
twisting stiffness for e23, bending stiffnesses for e31 and e12), the body-frame
curvature bivector is

    Omega_B = II^-1 (R~ C R),

and the frame and centre line follow

    dR/dlambda = -1/2 R Omega_B,        dx/dlambda = R e1 R~.

This is Kirchhoff's kinetic analogy: R~ C R obeys Euler's equations of a free rigid
body with inertia II, so the elastic energy density 1/2 (R~ C R) . Omega_B is
conserved.  Printed and plotted checks: the RK4 norm drift of the unnormalised rotor,
the energy drift, and the step-halving difference of the centre line (the integration
error estimate, RK4 for R plus end-corrected trapezoid quadrature for x).
(Doran & Lasenby, "Geometric Algebra for Physicists", CUP 2003, section 6.3.)

Run:  python examples/elastic_rod.py --out elastic_rod.png
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

import numpy as np

from gavision import Rotor
from gavision.integrate import integrate_rotor_ode


def solve_rod(
    couple: Sequence[float] = (0.35, 1.0, 0.25),
    stiffness: Sequence[float] = (0.6, 1.0, 2.5),
    length: float = 30.0,
    steps: int = 2000,
) -> dict[str, Any]:
    """Integrate the rod; returns rotors, centre line and the conservation checks.

    couple: m (3,), the couple vector (C = I m, components (b23, b31, b12) = m),
    in the space frame; stiffness: (k_twist, k_bend2, k_bend3) in the material frame;
    length: arclength; steps: RK4 steps.
    """
    m = np.asarray(couple, dtype=np.float64)
    k = np.asarray(stiffness, dtype=np.float64)
    lam = np.linspace(0.0, length, steps + 1)

    def rate(_t: Any, psi: np.ndarray) -> np.ndarray:
        r = Rotor(psi / np.linalg.norm(psi, axis=-1, keepdims=True))
        body_couple = r.apply(m, inverse=True)  # R~ (I m) R = I (R~ m R)
        return body_couple / k  # Omega_B = II^-1 (R~ C R), as a vector (dual)

    traj = integrate_rotor_ode(rate, Rotor.identity(), lam, frame="body")
    tangents = traj.rotors.apply(np.array([1.0, 0.0, 0.0]))  # (T+1, 3)
    body = traj.rotors.apply(m, inverse=True)
    # x = integral of the tangent: trapezoid with the Euler-Maclaurin end correction
    # -h^2/12 (t'(lam) - t'(0)), t' = R (omega_B x e1) R~ known exactly: 4th order.
    h = lam[1] - lam[0]
    dtan = traj.rotors.apply(np.cross(body / k, np.array([1.0, 0.0, 0.0])))
    steps_x = 0.5 * (tangents[1:] + tangents[:-1]) * h
    x = np.concatenate([np.zeros((1, 3)), np.cumsum(steps_x, axis=0)], axis=0)
    x = x - h * h / 12.0 * (dtan - dtan[0])
    energy = 0.5 * np.sum(body * body / k, axis=-1)
    return {
        "arclength": lam,
        "rotors": traj.rotors,
        "x": x,
        "norm_drift": traj.norm_drift,
        "energy_drift": np.abs(energy - energy[0]),
    }


def draw(result: dict[str, Any], out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = result["x"]
    lam = result["arclength"]
    fig = plt.figure(figsize=(10, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(x[:, 0], x[:, 1], x[:, 2], lw=2, color="tab:blue")
    # material frame (e2 director) every few samples, to show the twist
    idx = np.linspace(0, len(lam) - 1, 40).astype(int)
    d2 = result["rotors"][idx].apply(np.array([0.0, 1.0, 0.0]))
    p = x[idx]
    ax.quiver(p[:, 0], p[:, 1], p[:, 2], d2[:, 0], d2[:, 1], d2[:, 2],
              length=0.6, color="tab:orange", lw=1)
    ax.scatter(*x[0], color="k", s=20)
    ax.set_title("centre line x(λ), director R e2 R~")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    span = (x.max(axis=0) - x.min(axis=0)).max() / 2
    mid = (x.max(axis=0) + x.min(axis=0)) / 2
    ax.set_xlim(mid[0] - span, mid[0] + span)
    ax.set_ylim(mid[1] - span, mid[1] + span)
    ax.set_zlim(mid[2] - span, mid[2] + span)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.semilogy(lam, np.abs(result["norm_drift"]) + 1e-18, label="| |ψ| − 1 | (RK4)")
    ax2.semilogy(lam, result["x_error"] + 1e-18, label="|x(h) − x(h/2)| (step halving)")
    ax2.semilogy(lam, result["energy_drift"] + 1e-18, label="energy drift")
    ax2.set_xlabel("arclength λ")
    ax2.set_title("integration checks")
    ax2.legend(loc="lower right", fontsize=8)
    fig.suptitle("Kirchhoff rod: dR/dλ = −½ R Ω_B,  Ω_B = 𝕀⁻¹(R~ C R)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="elastic_rod.png", help="PNG path to write")
    parser.add_argument("--steps", type=int, default=2000, help="RK4 steps")
    parser.add_argument("--length", type=float, default=30.0, help="rod length")
    args = parser.parse_args(argv)
    result = solve_rod(length=args.length, steps=args.steps)
    fine = solve_rod(length=args.length, steps=2 * args.steps)
    result["x_error"] = np.linalg.norm(result["x"] - fine["x"][::2], axis=-1)
    draw(result, args.out)
    print(f"wrote {args.out}")
    print(f"max |norm drift| = {np.abs(result['norm_drift']).max():.2e}, "
          f"max step-halving error of x = {result['x_error'].max():.2e}, "
          f"max energy drift = {result['energy_drift'].max():.2e}")
    return result


if __name__ == "__main__":
    main()
