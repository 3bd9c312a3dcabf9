"""Lobe plots: the data they show, and the PNG they write."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from gonio import brdf, plots
from gonio.errors import DataError


def test_a_glossy_lobe_peaks_at_the_mirror_angle_and_a_retro_lobe_at_the_light():
    glossy = plots.plane_of_incidence(brdf.get("ggx"), {"alpha": 0.05, "f0": 1.0}, math.radians(40))
    assert glossy.theta_o[np.argmax(glossy.radiance)] == pytest.approx(math.radians(40), abs=0.02)
    retro = plots.plane_of_incidence(
        brdf.get("retro"), {"rho_r": 1.0, "n": 200.0}, math.radians(40)
    )
    assert retro.theta_o[np.argmax(retro.radiance)] == pytest.approx(-math.radians(40), abs=0.02)


def test_a_lambertian_lobe_is_radiance_proportional_to_cos_theta_o():
    lobe = plots.plane_of_incidence(brdf.get("lambert"), {"rho": 0.5}, 0.3)
    np.testing.assert_allclose(lobe.radiance, 0.5 / math.pi * np.cos(lobe.theta_o), rtol=1e-12)


def test_the_png_holds_one_panel_per_lobe_with_ink_on_it(tmp_path: Path):
    lobes = [
        plots.plane_of_incidence(brdf.get("lambert"), {"rho": 0.5}, 0.5, "matte"),
        plots.plane_of_incidence(brdf.get("ggx"), {"alpha": 0.2, "f0": 0.5}, 0.5, "gloss"),
    ]
    path = plots.write_lobes_png(lobes, tmp_path / "lobes.png", columns=2)
    image = cv2.imread(str(path))
    assert image is not None
    assert image.shape == (210, 640, 3)
    left, right = image[:, :320], image[:, 320:]
    assert (left < 128).any()
    assert (right < 128).any()
    assert not (left == right).all()
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_an_unwritable_plot_path_is_a_data_error(tmp_path: Path):
    lobe = plots.plane_of_incidence(brdf.get("lambert"), {"rho": 0.5}, 0.5, "matte")
    with pytest.raises(DataError, match="cannot write the plot"):
        plots.write_lobes_png([lobe], tmp_path / "missing-folder" / "lobes.png")
