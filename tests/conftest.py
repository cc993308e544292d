"""Shared test set-up: the package must never change torch's global default dtype.

Users (SB3 policies among them) run with torch's float32 default; the models do their maths
in float64 explicitly. Every test starts under the float32 default and must leave it so.
"""

import pytest

try:
    import torch
except ImportError:  # pragma: no cover - torch is a test dependency
    torch = None


@pytest.fixture(autouse=True)
def _float32_default_dtype():
    if torch is None:
        yield
        return
    torch.set_default_dtype(torch.float32)
    yield
    changed = torch.get_default_dtype()
    torch.set_default_dtype(torch.float32)
    assert changed == torch.float32, f"the test left torch's default dtype at {changed}"


@pytest.fixture(scope="module")
def one_torch_thread():
    """Tiny models: one torch thread is fastest and immune to oversubscribed cores. A module that
    trains tiny models sets ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
