import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # shared test helpers (wire_emulation), importlib mode


@pytest.fixture(autouse=True)
def _subnormals_back_after_training():
    """The trainer flushes denormals for the whole process (torch.set_flush_denormal, for CPU matmul
    speed); a test that ran it in-process left later tests' float arithmetic, and hypothesis's
    subnormal draws, without them."""
    yield
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_flush_denormal(False)
