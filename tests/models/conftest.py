import jax
import pytest


@pytest.fixture(autouse=True)
def strict_rank_promotion():
    """Model code must not rely on implicit rank promotion (as in tests/core)."""
    with jax.numpy_rank_promotion("raise"):
        yield
