r"""
The rotor equation of a static elastic rod
==========================================

A Kirchhoff rod under a constant internal couple ``C = I m``: its material frame along
the arclength λ is a rotor R(λ) (e1 the tangent, e2 and e3 the section's principal axes),
and with a linear constitutive law of stiffness map :math:`\mathbb{I}`,

.. math::

    \frac{dR}{d\lambda} = -\tfrac12 R\, \Omega_B, \qquad
    \Omega_B = \mathbb{I}^{-1} (\tilde R C R), \qquad
    \frac{dx}{d\lambda} = R e_1 \tilde R.

This is Kirchhoff's kinetic analogy: ``R~ C R`` obeys Euler's equations of a free rigid
body with inertia :math:`\mathbb{I}`, so the energy density ½ (R~ C R)·Ω_B is conserved along the rod.
:func:`gavision.integrate_rotor_ode` integrates the rotor equation by RK4 on the
unnormalised even element ψ (products of even elements only), and reports how far the
norm of ψ drifts from 1; the centre line is the integral of the tangent. The model and its
checks live in ``examples/elastic_rod.py`` (Doran & Lasenby, *Geometric Algebra for
Physicists*, section 6.3); this page runs it and draws it.
"""

# %%
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

try:
    HERE = Path(__file__).resolve().parent
except NameError:  # sphinx-gallery runs the script in its own folder, without __file__
    HERE = Path.cwd()
sys.path.insert(0, str(HERE.parent))  # examples/
from elastic_rod import solve_rod  # noqa: E402

steps = 1000
rod = solve_rod(length=30.0, steps=steps)
fine = solve_rod(length=30.0, steps=2 * steps)
x_error = np.linalg.norm(rod["x"] - fine["x"][::2], axis=-1)
print(f"max | |psi| - 1 | = {np.abs(rod['norm_drift']).max():.1e}, "
      f"step-halving error of x = {x_error.max():.1e}, "
      f"energy drift = {rod['energy_drift'].max():.1e}")

# %%
# The centre line with the e2 director every few samples (the twist of the section),
# and the three integration checks along the rod.
x, lam = rod["x"], rod["arclength"]
fig = plt.figure(figsize=(11, 4.8))
ax = fig.add_subplot(1, 2, 1, projection="3d")
ax.plot(x[:, 0], x[:, 1], x[:, 2], lw=2, color="tab:blue")
idx = np.linspace(0, len(lam) - 1, 40).astype(int)
d2 = np.asarray(rod["rotors"][idx].apply(np.array([0.0, 1.0, 0.0])))
ax.quiver(x[idx, 0], x[idx, 1], x[idx, 2], d2[:, 0], d2[:, 1], d2[:, 2], length=0.6,
          color="tab:orange", lw=1)
ax.scatter(*x[0], color="k", s=20)
span = (x.max(axis=0) - x.min(axis=0)).max() / 2
mid = (x.max(axis=0) + x.min(axis=0)) / 2
for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), mid):
    setter(c - span, c + span)
ax.set_title("centre line x(λ) and director R e2 R~")

ax2 = fig.add_subplot(1, 2, 2)
ax2.semilogy(lam, np.abs(rod["norm_drift"]) + 1e-18, label="| |ψ| − 1 |  (RK4)")
ax2.semilogy(lam, x_error + 1e-18, label="|x(h) − x(h/2)|  (step halving)")
ax2.semilogy(lam, rod["energy_drift"] + 1e-18, label="energy drift")
ax2.set_xlabel("arclength λ")
ax2.set_title("integration checks")
ax2.legend(loc="lower right", fontsize=8)
fig.tight_layout()
plt.show()
