"""Host-device synchronisation on the torch path, checked without a GPU.

A CUDA tensor takes the array-API reference path (the native kernels serve CPU arrays only),
so the reference path is run here on CPU tensors with the native kernels disabled, while
every operation that would wait for a device (``Tensor.item``, ``bool`` / ``int`` /
``float`` of a tensor, ``tolist``, ``numpy``, ``cpu``, ``nonzero``) is recorded with the
gavision function that called it. The test pins the documented set:

* the backward passes (gavision.optim.implicit) synchronise nowhere;
* each forward synchronises only at the call sites listed in ``ALLOWED`` below, each for
  a documented reason, and the number of synchronisations does not grow with the batch
  (nothing per problem). Reasons: ``validate`` (a structural error must be raised: NaN /
  infinity, weights), ``rescale`` (the exact power-of-two rescaling runs only when a scene
  is out of range), ``skip`` (a rare branch, e.g. the reflection fix, the exact
  per-problem rmse, the second P3P search, is skipped when no problem needs it: one flag
  read instead of the work), ``converge`` (the LM's active set: one count per iteration,
  bounded by ``max_iterations``, as RANSAC's stopping rule is), ``cpu`` (a zero-copy
  ``numpy()`` view taken only of CPU tensors, for the native fast path: a device tensor
  returns before it).

A new synchronisation in a torch forward or backward makes this test fail: remove it
(``where`` instead of ``if``) or add it here with its reason. The two-view estimators solve
in numpy (one transfer of the points to the host a call) and are not listed.
"""

from __future__ import annotations

import collections
import contextlib
import os
import traceback

import pytest

torch = pytest.importorskip("torch")

import gavision as gv  # noqa: E402
from data_synth import make_3d3d, make_absolute_pose  # noqa: E402
from gavision.kernels import dispatch  # noqa: E402

_PKG = os.path.dirname(os.path.abspath(gv.__file__)) + os.sep
_METHODS = ("item", "__bool__", "__int__", "__float__", "__index__", "tolist", "numpy", "cpu",
            "nonzero")

# (module, function) -> reason; see the module docstring
ALLOWED = {
    ("_backend", "check_finite"): "validate",
    ("registration", "_check_sums"): "validate",
    ("validation", "check_weights"): "validate",
    ("validation", "normalise_weights"): "validate",
    ("rotor", "_unit_components"): "validate",  # init / result rotors: finite, unit
    ("absolute_pose", "refine_absolute_pose"): "validate",  # init rotor not zero
    ("validation", "scale_factors"): "rescale",
    ("registration", "_native_call"): "cpu",  # zero-copy .numpy() of CPU tensors only
    ("registration", "_fit"): "skip",  # the exact rmse pass when the moments' one cancels
    ("registration", "_closed_form"): "skip",  # NON_FINITE fix-up of an overflowing rmse
    ("registration", "_reflection"): "skip",  # the reflection test's second pass
    ("registration", "_refine_reflection"): "skip",
    ("kernels/moments", "any"): "skip",  # QCP's fallbacks (float32 adjugate columns)
    ("solvers/pnp", "p3p_hypotheses"): "skip",  # the rare second P3P pass
    ("absolute_pose", "_wider_search"): "skip",  # the wider search for failed problems
    ("absolute_pose", "_init_components"): "skip",
    ("registration", "refine_rigid"): "converge",  # IRLS active set, once an iteration
    ("optim/lm_pose", "lm_pose"): "converge",  # LM active set, once an iteration
}


@contextlib.contextmanager
def recorded_syncs():
    """Patch the synchronising tensor methods; yield a Counter of (module, function)."""
    hits: collections.Counter = collections.Counter()
    saved = {}

    def wrap(name, orig):
        def f(self, *args, **kwargs):
            frames = [fr for fr in traceback.extract_stack()[:-1] if fr.filename.startswith(_PKG)]
            if frames:
                mod = frames[-1].filename[len(_PKG):].removesuffix(".py").replace(os.sep, "/")
                hits[(mod, frames[-1].name)] += 1
            return orig(self, *args, **kwargs)
        return f

    for name in _METHODS:
        saved[name] = getattr(torch.Tensor, name)
        setattr(torch.Tensor, name, wrap(name, saved[name]))
    try:
        yield hits
    finally:
        for name, orig in saved.items():
            setattr(torch.Tensor, name, orig)


@pytest.fixture
def reference_path():
    dispatch.set_native_enabled(False)
    yield
    dispatch.set_native_enabled(True)


def _rigid_inputs(b, n=30):
    p = make_3d3d(b, n, noise=0.01, seed=b)
    return torch.tensor(p.src), torch.tensor(p.dst), torch.rand(b, n, dtype=torch.float64) + 0.5


def _pnp_inputs(b, n=30):
    q = make_absolute_pose(b, n, pixel_noise=0.5, seed=b)
    return (torch.tensor(q.points2d), torch.tensor(q.points3d), q.K,
            (torch.tensor(q.rotor), torch.tensor(q.translation)))


def _rigid_cases():
    return {
        "rotation": lambda s, d, w: gv.estimate_rotation(s, d, w),
        "rigid": lambda s, d, w: gv.estimate_rigid(s, d, w),
        "similarity": lambda s, d, w: gv.estimate_rigid(s, d, scale=True),
        "refine_rigid": lambda s, d, w: gv.refine_rigid(s, d, max_iterations=10),
    }


def _pnp_cases():
    return {
        "absolute_pose": lambda u, X, K, i: gv.estimate_absolute_pose(u, X, K, max_iterations=10),
        "refine_absolute_pose": lambda u, X, K, i: gv.refine_absolute_pose(
            u, X, K, i, max_iterations=10),
    }


def _loss(e):
    out = e.rotor.components.sum()
    for name in ("translation", "rmse", "reprojection_rmse", "scale"):
        if hasattr(e, name):
            out = out + getattr(e, name).sum()
    return out


@pytest.mark.parametrize("case", list(_rigid_cases()) + list(_pnp_cases()))
def test_backward_never_synchronises(case, reference_path):
    if case in _rigid_cases():
        s, d, w = _rigid_inputs(3)
        x = s.clone().requires_grad_(True)
        e = _rigid_cases()[case](x, d.clone().requires_grad_(True), w.requires_grad_(True))
    else:
        u, X, K, init = _pnp_inputs(3)
        x = u.clone().requires_grad_(True)
        e = _pnp_cases()[case](x, X.clone().requires_grad_(True), K, init)
    loss = _loss(e)
    with recorded_syncs() as hits:
        loss.backward()
    assert dict(hits) == {}
    assert torch.isfinite(x.grad).all() and float(x.grad.abs().max()) > 0


@pytest.mark.parametrize("grad", [False, True])
@pytest.mark.parametrize("case", list(_rigid_cases()) + list(_pnp_cases()))
def test_forward_synchronises_only_where_documented(case, grad, reference_path):
    counts = []
    for b in (2, 16):
        if case in _rigid_cases():
            s, d, w = _rigid_inputs(b)
            args = (s.requires_grad_(grad), d, w)
            fn = _rigid_cases()[case]
        else:
            u, X, K, init = _pnp_inputs(b)
            args = (u.requires_grad_(grad), X, K, init)
            fn = _pnp_cases()[case]
        with recorded_syncs() as hits:
            fn(*args)
        unexpected = {k: v for k, v in hits.items() if k not in ALLOWED}
        assert unexpected == {}, f"undocumented host synchronisation(s) in {case}: {unexpected}"
        counts.append(sum(v for k, v in hits.items() if ALLOWED[k] != "converge"))
    # nothing per problem: the same number of synchronisations for 2 and 16 problems
    assert counts[0] == counts[1]


def test_recorder_sees_a_synchronisation(reference_path):
    s, d, _ = _rigid_inputs(2)
    s[0, 0, 0] = float("nan")
    with recorded_syncs() as hits, pytest.raises(gv.errors.NonFiniteError):
        gv.estimate_rigid(s, d)
    assert sum(hits.values()) >= 1 and all(k in ALLOWED for k in hits)
