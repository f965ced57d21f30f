"""Test configuration: JIT cache off (Numba's cache misses edits to helpers in
other files), fixed hypothesis profile, and the device list every
device-parametrized test runs on."""

import os

os.environ.setdefault("HIVOX_JIT_CACHE", "0")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile("hivox", deadline=None, derandomize=True, max_examples=60,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.load_profile("hivox")


def cuda_available():
    if os.environ.get("NUMBA_ENABLE_CUDASIM") == "1":
        return False
    try:
        from numba import cuda
        return cuda.is_available()
    except Exception:  # noqa: BLE001 - any failure means no usable GPU
        return False


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
