"""DNG files gonio writes are read back bit-exact by the real LibRaw (through rawpy)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rawpy

from gonio.dng import CFA_PATTERNS, MIN_SIZE, write_dng


@pytest.mark.parametrize("bits", [12, 14, 16])
@pytest.mark.parametrize("cfa", sorted(CFA_PATTERNS))
def test_cfa_frames_round_trip_through_libraw(tmp_path: Path, cfa: str, bits: int) -> None:
    white = 2**bits - 1
    black = (64, 60, 70)  # per colour: R, G, B
    data = np.random.default_rng(bits).integers(0, white + 1, size=(48, 64)).astype(np.uint16)
    path = write_dng(
        tmp_path / "frame.dng",
        data,
        cfa=cfa,
        black_level=black,
        white_level=white,
        camera_model="gonio test",
        exposure_s=1 / 250,
        iso=200,
    )
    with rawpy.imread(str(path)) as raw:
        assert np.array_equal(raw.raw_image_visible, data)
        assert raw.white_level == white
        colours = raw.raw_colors_visible[:2, :2].ravel()
        # the file's CFA: position (0,0),(0,1),(1,0),(1,1) carries these colours
        assert [int(c) if c != 3 else 1 for c in colours] == list(CFA_PATTERNS[cfa])
        # rawpy indexes black levels by colour, not by position
        per_colour = raw.black_level_per_channel
        assert (per_colour[0], per_colour[1], per_colour[2], per_colour[3]) == (64, 60, 70, 60)


def test_monochrome_frames_have_no_cfa(tmp_path: Path) -> None:
    data = np.arange(32 * 40, dtype=np.uint16).reshape(32, 40)
    path = write_dng(
        tmp_path / "mono.dng", data, cfa=None, black_level=(10,), white_level=4095, camera_model="m"
    )
    with rawpy.imread(str(path)) as raw:
        assert raw.num_colors == 1
        assert np.array_equal(raw.raw_image_visible, data)


def test_a_frame_libraw_would_reject_is_refused_before_writing(tmp_path: Path) -> None:
    small = np.zeros((MIN_SIZE - 2, 64), dtype=np.uint16)
    with pytest.raises(ValueError, match="smaller than 22 x 22"):
        write_dng(
            tmp_path / "x.dng",
            small,
            cfa="RGGB",
            black_level=(0, 0, 0),
            white_level=4095,
            camera_model="x",
        )
    assert not list(tmp_path.iterdir())
    with pytest.raises(ValueError, match="uint16"):
        write_dng(
            tmp_path / "x.dng",
            small.astype(np.int32),
            cfa="RGGB",
            black_level=(0, 0, 0),
            white_level=4095,
            camera_model="x",
        )
