"""The example pairs shipped with installed packages."""

import numpy as np
import pytest

from ps_jax.examples import load_motorcycle


@pytest.fixture(scope="module")
def motorcycle():
    pytest.importorskip("skimage", reason="the Motorcycle pair ships with scikit-image")
    return load_motorcycle()


def test_load_motorcycle(motorcycle):
    left, right, disp = motorcycle
    assert left.shape == right.shape == (500, 741, 3) and left.dtype == np.uint8
    assert disp.shape == (500, 741) and disp.dtype == np.float32
    finite = np.isfinite(disp)
    assert finite.mean() == pytest.approx(1 - 27226 / (500 * 741))
    assert 7.0 < disp[finite].min() < disp[finite].max() < 60.0
