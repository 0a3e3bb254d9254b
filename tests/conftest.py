import pytest
import torch


@pytest.fixture
def float64():
    """Build modules in float64 from the start, so parameters carry no float32 rounding."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(previous)
