"""
Rotor interpolation: slerp, the geodesic, and a C2 rotor spline
===============================================================

Four key orientations of a body frame, interpolated three ways:

* :func:`gavision.slerp` between consecutive keys, ``R(t) = R0 (R~0 R1)^t``: the
  constant-angular-velocity path (the solution of ``dR/dt = -1/2 Omega R`` with a
  constant bivector Omega), piecewise, with a jump in angular velocity at every key;
* :class:`gavision.Slerp`, scipy's ``Slerp`` with the same arguments (the same path);
* :class:`gavision.RotorSpline`, scipy's ``RotationSpline``: a cubic in the rotation
  vector between keys with continuous angular velocity and acceleration.

The figures show the path of the body's e1 axis on the unit sphere and the angular
speed along each path (from finite differences of the rotors, ``2 |log(R~(t) R(t+h))| / h``).
"""

# %%
import matplotlib.pyplot as plt
import numpy as np

import gavision as gv

times = np.array([0.0, 1.0, 2.0, 3.0])
keys = gv.Rotor.from_euler("ZYX", [[0, 0, 0], [90, 30, 0], [180, -20, 40], [230, 40, 10]],
                           degrees=True)
t = np.linspace(0.0, 3.0, 601)

piecewise = gv.Slerp(times, keys)(t)
# the same path from the two-rotor function, key interval by key interval
k = np.minimum(np.searchsorted(times, t, side="right") - 1, len(times) - 2)
two_rotor = gv.slerp(keys[k], keys[k + 1], (t - times[k]) / (times[k + 1] - times[k]))
spline = gv.RotorSpline(times, keys)(t)
print("Slerp vs slerp: max angle %.1e rad"
      % float((piecewise.inv() * two_rotor).magnitude().max()))


def angular_speed(path, h):
    step = path[:-1].inv() * path[1:]
    return 2 * np.linalg.norm(np.asarray(gv.log(step)), axis=-1) / h


# %%
# The body's e1 axis on the unit sphere: slerp runs along great circles between keys,
# the spline bends smoothly through them.
e1 = np.array([1.0, 0.0, 0.0])
fig = plt.figure(figsize=(11, 4.5))
ax = fig.add_subplot(1, 2, 1, projection="3d")
u, v = np.mgrid[0 : 2 * np.pi : 40j, 0 : np.pi : 20j]
ax.plot_wireframe(np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v), color="0.85", lw=0.4)
for path, style, label in [(piecewise, "-", "slerp (piecewise geodesic)"),
                           (spline, "--", "RotorSpline (C2)")]:
    p = np.asarray(path.apply(e1))
    ax.plot(p[:, 0], p[:, 1], p[:, 2], style, lw=2, label=label)
kp = np.asarray(keys.apply(e1))
ax.scatter(kp[:, 0], kp[:, 1], kp[:, 2], color="k", s=30, label="keys")
ax.set_box_aspect((1, 1, 1))
ax.set_title("R(t) e1 R~(t)")
ax.legend(loc="upper left", fontsize=8)

ax2 = fig.add_subplot(1, 2, 2)
h = t[1] - t[0]
ax2.plot(t[1:], angular_speed(piecewise, h), label="slerp")
ax2.plot(t[1:], angular_speed(spline, h), "--", label="RotorSpline")
for tk in times:
    ax2.axvline(tk, color="0.7", lw=0.8)
ax2.set_xlabel("t")
ax2.set_ylabel("|ω| (rad per unit time)")
ax2.set_title("angular speed: constant per interval vs continuous")
ax2.legend()
fig.tight_layout()

# %%
# The rotor components themselves: the sign of a rotor is free (R and -R are one
# rotation); slerp takes the shorter arc, so consecutive keys are joined through the
# nearer of +R and -R.
fig, ax = plt.subplots(figsize=(7, 3.2))
comp = np.asarray(piecewise.components)
for i, name in enumerate(["s", "b23", "b31", "b12"]):
    ax.plot(t, comp[:, i], label=name)
ax.set_xlabel("t")
ax.set_title("slerp path: rotor components (s, b23, b31, b12)")
ax.legend(ncol=4, fontsize=8)
fig.tight_layout()
plt.show()
