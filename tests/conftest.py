import os
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
# Reference material that sits beside the checkout on developer machines and in CI; tests that
# need it skip when it is absent (a user's checkout has none).
SHARED = Path(os.environ.get("BCLFILTER_SHARED", REPO.parent / "shared"))


@pytest.fixture(autouse=True)
def _two_threads():
    torch.set_num_threads(2)
    yield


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
