"""Shared test set-up: headless rendering and the path of the real test data."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # must precede the first `import mujoco`

import pytest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def testdata() -> Path:
    """``../shared/testdata`` (real recordings); tests using it skip when it is absent."""
    path = SHARED / "testdata"
    if not path.is_dir():
        pytest.skip(f"real test data not found at {path}")
    return path


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """One torch intra-op thread in tests: on a shared 2-core machine two spinning threads can be ~100x slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
