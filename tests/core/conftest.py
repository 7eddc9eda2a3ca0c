import jax
import pytest


@pytest.fixture(autouse=True)
def strict_rank_promotion():
    """Core code must not rely on implicit rank promotion."""
    with jax.numpy_rank_promotion("raise"):
        yield
