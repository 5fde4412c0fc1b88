import pytest

from renderer.render import Renderer


@pytest.fixture(scope="module")
def renderer():
    """One headless GL renderer per test module."""
    r = Renderer()
    yield r
    r.release()
