"""Shared fixtures: every backend-aware test runs on numpy and torch."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from gavision.kernels.dispatch import set_native_enabled

# Property tests are derandomised so that CI and every developer see the same examples,
# and never fail for being slow on a loaded machine.
settings.register_profile(
    "gavision", derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "gavision"))

try:
    import torch
except ImportError:  # torch is an extra
    torch = None
else:
    # Small tensors on a shared 2-core machine: one intra-op thread is far faster.
    torch.set_num_threads(1)

BACKENDS = ["numpy"] + (["torch"] if torch is not None else [])

# GAVISION_TEST_DEVICE=cuda runs every torch-backend test on that device (GPU checks).
TORCH_DEVICE = os.environ.get("GAVISION_TEST_DEVICE", "cpu")


class Backend:
    """Converts numpy test data to the backend under test and back."""

    def __init__(self, name: str, dtype: str = "float64"):
        self.name = name
        self.dtype = dtype

    def asarray(self, x):
        x = np.asarray(x, dtype=np.float64)
        if self.name == "numpy":
            return x
        return torch.as_tensor(x, dtype=getattr(torch, self.dtype), device=TORCH_DEVICE)

    @staticmethod
    def to_numpy(x):
        if torch is not None and isinstance(x, torch.Tensor):
            return x.detach().cpu().numpy()
        return np.asarray(x)

    def __repr__(self) -> str:
        return f"Backend({self.name})"


@pytest.fixture(params=BACKENDS)
def backend(request) -> Backend:
    return Backend(request.param)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def rotor_angle_between(r1, r2) -> np.ndarray:
    """Angle (rad) of the relative rotation between rotor component arrays, sign-invariant.

    Uses 2 atan2(|<R2~ R1>_2|, |<R2~ R1>_0|) of the relative rotor, accurate near 0 and pi.
    """
    a = np.asarray(Backend.to_numpy(r1), dtype=np.float64)
    b = np.asarray(Backend.to_numpy(r2), dtype=np.float64)
    w1, v1 = a[..., 0], a[..., 1:]
    w2, v2 = b[..., 0], -b[..., 1:]  # reverse of r2
    # (w2 + I v2)(w1 + I v1) = (w2 w1 - v2.v1) + I (w2 v1 + w1 v2 - v2 x v1)
    s = w2 * w1 - np.sum(v2 * v1, axis=-1)
    v = w2[..., None] * v1 + w1[..., None] * v2 - np.cross(v2, v1)
    return 2.0 * np.arctan2(np.linalg.norm(v, axis=-1), np.abs(s))


def run_reference(fn):
    """fn() on the reference (array-API) path: native dispatch off for the call, then on
    again (the native-vs-reference parity tests compare the two)."""
    set_native_enabled(False)
    try:
        return fn()
    finally:
        set_native_enabled(True)


def both_paths(fn, *args, **kwargs):
    """(``fn(*args, **kwargs)`` on the native path, the same call on the reference path):
    the pair the native-vs-reference parity tests compare."""
    return fn(*args, **kwargs), run_reference(lambda: fn(*args, **kwargs))
