"""The compiled core is built, loadable, and its thread pool gives the serial result."""

from __future__ import annotations

import numpy as np
import pytest

from gavision import _native


def test_native_module_loads():
    mod = _native.get()
    assert mod is not None, "the C++ extension was not built (pip install -e .)"
    info = _native.build_info()
    assert info["native"] in ("_native_base", "_native_v3")
    if mod.cpu_supports_avx2_fma() and info["mode"] == "auto":
        assert info["native"] == "_native_v3"


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_thread_pool_matches_serial(threads):
    mod = _native.get()
    x = np.random.default_rng(0).normal(size=(10_000, 3))
    np.testing.assert_array_equal(mod._selftest_sum_rows(x, threads), mod._selftest_sum_rows(x, 1))
    np.testing.assert_allclose(mod._selftest_sum_rows(x, threads), x.sum(axis=1), rtol=1e-15)


def test_set_num_threads_validates():
    from gavision.errors import OptionError

    with pytest.raises(OptionError, match="num_threads"):
        _native.set_num_threads(0)
    _native.set_num_threads(1)
    assert _native.get_num_threads() == 1


def test_public_set_num_threads_reaches_the_batched_kernels():
    import gavision as gv
    from data_synth import make_3d3d

    p = make_3d3d(4096, 10, noise=0.01, seed=0)
    one = gv.estimate_rigid(p.src, p.dst)
    gv.set_num_threads(2)
    try:
        assert gv.get_num_threads() == 2 and _native.get().get_num_threads() == 2
        two = gv.estimate_rigid(p.src, p.dst)
    finally:
        gv.set_num_threads(1)
    np.testing.assert_array_equal(one.rotor.components, two.rotor.components)
    np.testing.assert_array_equal(one.translation, two.translation)
