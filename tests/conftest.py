"""Shared fixtures: floating-point errors raise, a seeded rng, and the shared data folder."""

import os
from pathlib import Path

import numpy as np
import pytest

import gsom_env  # noqa: F401  (first: it sets OpenMP's wait before a test module imports torch, gsom_env/openmp.py)

DATA_DIR = Path(
    os.environ.get("GSOM_ENV_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data")
).resolve()


@pytest.fixture(autouse=True)
def _raise_on_float_errors():
    old = np.seterr(all="raise", under="ignore")
    yield
    np.seterr(**old)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def data_path(*parts) -> Path:
    """Path under ../shared/data, or skip the test with a clear reason where it is absent."""
    p = DATA_DIR.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real-data test: {p} not found (set GSOM_ENV_DATA or provide ../shared/data)")
    return p


@pytest.fixture
def shared_data():
    return data_path
