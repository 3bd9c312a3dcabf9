"""The calibration figures' plumbing: a figure that fails, the CLI's line, the dark histogram.

The figures of real calibrations are checked beside the runs that make them
(test_radiometric.py, test_geometric.py, test_kinematic.py, test_cli_calib.py).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from calib import commands, plots
from gonio import cli


def _fails(error: Exception) -> Any:
    def draw(result: object, path: Path) -> None:
        path.write_bytes(b"half a png")
        raise error

    return draw


def test_a_figure_matplotlib_cannot_draw_is_a_note_and_leaves_no_stale_file(
    tmp_path: Path,
) -> None:
    path = tmp_path / "calib.toml.files" / "radiometric.png"
    path.parent.mkdir()
    path.write_bytes(b"last week's figure")
    payload: dict[str, Any] = {"notes": []}
    commands._plot(_fails(ValueError("Axis limits cannot be NaN or Inf")), None, path, payload)
    assert payload["plot"] is None
    (note,) = payload["notes"]
    assert "radiometric.png could not be drawn (Axis limits cannot be NaN or Inf)" in note
    assert "the calibration is written" in note
    assert not path.exists()


def test_an_error_that_is_not_the_datas_is_not_swallowed(tmp_path: Path) -> None:
    payload: dict[str, Any] = {"notes": []}
    with pytest.raises(TypeError, match="a bug"):
        commands._plot(_fails(TypeError("a bug")), None, tmp_path / "kinematic.png", payload)
    assert "plot" not in payload


def test_a_figure_drawn_is_in_the_payload(tmp_path: Path) -> None:
    payload: dict[str, Any] = {"notes": []}
    commands._plot(lambda _r, p: p.write_bytes(b"png"), None, tmp_path / "g" / "x.png", payload)
    assert payload == {"notes": [], "plot": str(tmp_path / "g" / "x.png")}


def test_the_human_output_names_the_plot(capsys: pytest.CaptureFixture[str]) -> None:
    payload = {"passes": True, "out": "c.toml", "notes": [], "plot": "c.toml.files/kinematic.png"}
    cli._calib_print(payload, ["offsets"], as_json=False)
    assert "plot: c.toml.files/kinematic.png\n" in capsys.readouterr().out
    cli._calib_print({**payload, "plot": None}, ["offsets"], as_json=False)
    assert "plot:" not in capsys.readouterr().out


def test_the_dark_histogram_bins_hold_whole_steps_of_every_channel() -> None:
    """Red and blue on a lattice of 0.1, green (two photosites) of 0.05: no empty bin inside."""
    rng = np.random.default_rng(2)
    red = 0.1 * rng.integers(-20, 50, 20_000) + 0.013
    green = 0.05 * rng.integers(-40, 100, 20_000) + 0.013
    edges = plots._lattice_bins([red, green], 100)
    assert 50 <= len(edges) - 1 <= 100
    for values in (red, green):
        counts, _ = np.histogram(values, bins=edges)
        assert counts.sum() == values.size
        inside = np.flatnonzero(counts)
        assert np.all(counts[inside[0] : inside[-1] + 1] > 0)
        # every bin holds the same number of lattice points (a uniform draw: the counts agree)
        assert counts[inside[1] : inside[-1]].std() < 0.25 * counts[inside[1] : inside[-1]].mean()
