"""A one-sided leaf that transmits light has a back side (pipeline/leaf_model.py
``has_back_side``), so its transfer keeps two sides (pipeline/transfer/stage.py ``_sides``)."""
from __future__ import annotations

import numpy as np

from pipeline import sh
from pipeline.model import Material
from pipeline.transfer.stage import TransferSettings, compute_transfer
from transfer_scenes import quad_plant


def test_a_one_sided_translucent_leaf_keeps_its_back_side():
    """A one-sided leaf that transmits has a back side in the leaf model (has_back_side), so
    its transfer has two sides. Closed form for an unoccluded card with ratio r = tau / rho:
    front = cos+(n) + r cos+(-n), back = cos+(-n) + r cos+(n). Before, such a plant (the flower
    bushes' glTF) stored its front alone and showed it on its backs too."""
    rho = np.array([0.1, 0.2, 0.1], np.float32)
    tau = np.array([0.05, 0.3, 0.02], np.float32)  # r = 0.5, 1.5, 0.2: unlike sides differ
    m = Material("leaf", role="leaf", double_sided=False, alpha_mode="OPAQUE",
                 reflectance=rho, transmittance=tau)
    plant = quad_plant(material=m)
    plant.leaf_id = np.zeros(2, np.int32)
    tr = compute_transfer(plant, TransferSettings(samples=2048, bands=2, shadowing=True, translucency=True,
                                                  interreflection=False, seed=1))
    assert tr.coeffs.shape[1] == 2
    n = np.array([0.0, 1.0, 0.0])
    r = (tau / rho).astype(np.float64)
    up, down = sh.clamped_cosine_coeffs(n, 2), sh.clamped_cosine_coeffs(-n, 2)
    for k in range(3):
        front = up + r[k] * down
        back = down + r[k] * up
        np.testing.assert_allclose(tr.coeffs[:, 0, k].mean(0), front, atol=0.01)
        np.testing.assert_allclose(tr.coeffs[:, 1, k].mean(0), back, atol=0.01)
