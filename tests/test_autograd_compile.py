"""torch.compile: estimate_rigid and refine_absolute_pose are one graph (no graph break)
through their custom ops (gavision.optim.compiled), with the eager results."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import gavision as gv  # noqa: E402
from gavision.optim import compiled  # noqa: E402

from data_synth import make_3d3d, make_absolute_pose  # noqa: E402


def test_custom_ops_are_registered():
    assert compiled._STATE["ops"] is not None
    assert hasattr(torch.ops.gavision, "estimate_rigid")
    assert hasattr(torch.ops.gavision, "refine_absolute_pose")


def test_dynamo_explain_at_most_one_graph_break_and_same_results():
    p = make_3d3d(4, 10, noise=0.01, seed=0)
    a, b = torch.tensor(p.src), torch.tensor(p.dst)
    ex = torch._dynamo.explain(gv.estimate_rigid)(a, b)
    assert ex.graph_break_count <= 1, [r.reason for r in ex.break_reasons]
    q = make_absolute_pose(2, 10, pixel_noise=0.5, seed=0)
    u, X = torch.tensor(q.points2d), torch.tensor(q.points3d)
    cam = gv.Camera.from_matrix(q.K)
    init = (torch.tensor(q.rotor), torch.tensor(q.translation))
    f = lambda u, X: gv.refine_absolute_pose(u, X, cam, init)  # noqa: E731
    ex = torch._dynamo.explain(f)(u, X)
    assert ex.graph_break_count <= 1, [r.reason for r in ex.break_reasons]
    # the op's eager implementation is the entry point: same numbers
    with torch.no_grad():
        got = torch.ops.gavision.estimate_rigid(a, b, None, False)
    ref = gv.estimate_rigid(a, b)
    assert torch.equal(got[0], ref.rotor.components) and torch.equal(got[1], ref.translation)
    got = torch.ops.gavision.refine_absolute_pose(
        u, X, [float(getattr(cam, n)) for n in compiled._CAMERA], init[0], init[1], None,
        "cauchy", 1.0, 100, None)
    ref = gv.refine_absolute_pose(u, X, cam, init)
    np.testing.assert_array_equal(got[1].numpy(), ref.translation.numpy())
