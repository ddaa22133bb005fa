"""Fixtures shared by every test folder. Scene generators live in ``tests/helpers.py``."""

import os
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
# Reference material that sits beside the checkout on developer machines and in CI; tests that
# need it skip when it is absent (a user's checkout has none).
SHARED = Path(os.environ.get("BCLFILTER_SHARED", REPO.parent / "shared"))

pytest.register_assert_rewrite("tests.helpers")


@pytest.fixture(autouse=True)
def _two_threads():
    torch.set_num_threads(2)
    yield


@pytest.fixture
def one_thread():
    """One torch thread for the test (the machine is shared: two threads under load spin
    for seconds), the previous count restored afterwards."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="session")
def random_model():
    """BCLNet with the default config and seeded random weights (``torch.manual_seed(0)``),
    in eval mode. Shared: tests must not change it (``.double()`` etc. work on a copy)."""
    from bclfilter.model import BCLNet, BCLNetConfig

    torch.manual_seed(0)
    return BCLNet(BCLNetConfig()).eval()


@pytest.fixture(scope="session")
def shipped_model():
    """The shipped default weights (``bclfilter.load_model()``). Shared: do not change it."""
    from bclfilter import load_model

    return load_model()


@pytest.fixture(scope="session")
def shared_data():
    """``shared/data`` beside the checkout (may not exist: tests skip on what they miss)."""
    return SHARED / "data"


@pytest.fixture
def shared_reference():
    ref = SHARED / "reference"
    if not (ref / "official_forward_vectors.pt").exists():
        pytest.skip(f"reference files not found under {ref}")
    return ref


@pytest.fixture
def shared_reference_or_none():
    """The reference folder when present, else None (for tests with a fallback)."""
    ref = SHARED / "reference"
    return ref if (ref / "official_forward_vectors.pt").exists() else None
