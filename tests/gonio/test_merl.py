"""MERL .binary export and import: layout, scale factors, binning, missing cells, bad files.

The expected values here come from the MERL layout written out independently in
this file (bin edges, cell centres, the half/difference rotation), never from
gonio.geometry's MERL helpers or the code under test.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from gonio import brdf
from gonio.errors import DataError
from gonio.samples import BRDFSamples
from gonio.store import MERL_MISSING, export_merl, import_merl

N_H, N_D, N_P = 90, 90, 180
N_CELLS = N_H * N_D * N_P
SCALE = np.array([1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0])
HALF_PI = 0.5 * math.pi
FILE_SIZE = 12 + 3 * 8 * N_CELLS


def cell_indices() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(i_h, i_d, i_p) of every cell in MERL's flat order i_p + 180 (i_d + 90 i_h)."""
    return tuple(a.ravel() for a in np.indices((N_H, N_D, N_P)))  # type: ignore[return-value]


def bin_box(i_h, i_d, i_p) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bin edges (theta_h, theta_d, phi_d), rad, shape (3, ...)."""
    lower = np.stack([(i_h / N_H) ** 2 * HALF_PI, i_d / N_D * HALF_PI, i_p / N_P * math.pi])
    upper = np.stack(
        [((i_h + 1) / N_H) ** 2 * HALF_PI, (i_d + 1) / N_D * HALF_PI, (i_p + 1) / N_P * math.pi]
    )
    return lower, upper


def directions(theta_h, theta_d, phi_d, phi_h=0.0) -> tuple[np.ndarray, np.ndarray]:
    """wi, wo from half/difference angles: w = R_z(phi_h) R_y(theta_h) d (Rusinkiewicz)."""
    ct, st = np.cos(theta_h), np.sin(theta_h)
    dx = np.sin(theta_d) * np.cos(phi_d)
    dy = np.sin(theta_d) * np.sin(phi_d)
    dz = np.cos(theta_d)
    out = []
    for sx in (1.0, -1.0):  # wo uses d' = (-d_x, -d_y, d_z)
        x1 = ct * sx * dx + st * dz
        y1 = sx * dy
        z1 = ct * dz - st * sx * dx
        c, s = np.cos(phi_h), np.sin(phi_h)
        out.append(np.stack(np.broadcast_arrays(c * x1 - s * y1, s * x1 + c * y1, z1), axis=-1))
    return out[0], out[1]


def merl_bytes(stored: np.ndarray, dims: tuple[int, int, int] = (N_H, N_D, N_P)) -> bytes:
    return struct.pack("<3i", *dims) + np.ascontiguousarray(stored, dtype="<f8").tobytes()


def read_table(path) -> tuple[tuple[int, ...], np.ndarray]:
    raw = path.read_bytes()
    assert len(raw) == FILE_SIZE
    dims = struct.unpack("<3i", raw[:12])
    return dims, np.frombuffer(raw, dtype="<f8", offset=12).reshape(3, N_CELLS)


# --------------------------------------------------------------------------- round trips


def test_a_synthetic_table_reads_back_at_the_cell_centres_and_writes_back_the_same_file(tmp_path):
    rng = np.random.default_rng(11)
    stored = rng.uniform(0.0, 5.0, (3, N_CELLS)) * 10.0 ** rng.uniform(-3, 2, (1, N_CELLS))
    missing = rng.random(N_CELLS) < 0.9  # sparse, as a measured table is, and quicker
    stored[:, missing] = -1.0
    one_negative = ~missing & (rng.random(N_CELLS) < 0.05)
    stored[1, one_negative] = -0.25  # a negative value in any channel marks the cell missing
    source = tmp_path / "synthetic.binary"
    source.write_bytes(merl_bytes(stored))

    samples = import_merl(source)

    lower, upper = bin_box(*cell_indices())
    centre = 0.5 * (lower + upper)
    wi, wo = directions(*centre)
    valid = np.all(stored >= 0.0, axis=0) & (wi[:, 2] >= 0.0) & (wo[:, 2] >= 0.0)
    assert 0 < valid.sum() < (~missing).sum()  # some cells are left out as below the horizon
    assert samples.channels == ("r", "g", "b")
    assert not samples.has_sigma
    assert len(samples) == valid.sum()
    np.testing.assert_array_equal(samples.value, stored[:, valid].T * SCALE)
    np.testing.assert_allclose(samples.wi, wi[valid], rtol=0, atol=1e-12)
    np.testing.assert_allclose(samples.wo, wo[valid], rtol=0, atol=1e-12)

    result = export_merl(samples, tmp_path / "again.binary")
    assert (result.samples, result.cells, result.dropped, result.clipped) == (
        valid.sum(),
        valid.sum(),
        0,
        0,
    )
    dims, back = read_table(tmp_path / "again.binary")
    assert dims == (90, 90, 180)
    np.testing.assert_allclose(back[:, valid], stored[:, valid], rtol=3 * 2.0**-53, atol=0)
    assert np.all(back[:, ~valid] == MERL_MISSING)
    assert MERL_MISSING < 0


def test_tabulation_positions_are_the_lower_bin_edges(tmp_path):
    stored = np.full((3, N_CELLS), -1.0)
    cells = [(0, 0, 0), (10, 20, 30), (45, 44, 179), (89, 0, 90)]
    flat = [i_p + N_P * (i_d + N_D * i_h) for i_h, i_d, i_p in cells]
    stored[:, flat] = [[1.0], [2.0], [3.0]]
    (tmp_path / "few.binary").write_bytes(merl_bytes(stored))
    i_h, i_d, i_p = (np.array(v) for v in zip(*cells, strict=True))
    lower, upper = bin_box(i_h, i_d, i_p)
    for positions, angles in (("tabulation", lower), ("centre", 0.5 * (lower + upper))):
        samples = import_merl(tmp_path / "few.binary", positions=positions)
        wi, wo = directions(*angles)
        assert len(samples) == len(cells), positions
        np.testing.assert_allclose(samples.wi, wi, rtol=0, atol=1e-12)
        np.testing.assert_allclose(samples.wo, wo, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(samples.value, np.tile([1.0, 2.0, 3.0], (4, 1)) * SCALE)


def test_model_samples_binned_to_merl_agree_with_the_model_at_cell_centres_to_the_binning_error(
    tmp_path,
):
    """Binning a smooth BRDF: the exact cell means, and the error against the model.

    In each of 4000 random cells (away from the horizon) the model is sampled at
    the 8 corners of a box of half-widths delta = (bin width) / 4 around the cell
    centre, each at a random phi_h and with wi and wo randomly swapped (isotropy
    and reciprocity put them all in the same cell).  The table must hold exactly
    the mean of the 8 values.  That mean differs from the model at the centre by
    the binning error, which for this symmetric placement is, to second order,
    1/2 sum_j f_jj delta_j^2 (first-order terms cancel).  The test predicts it
    from the model's own second differences at the centre and requires the
    table's error to match within 2 % of the size of those terms (measured over
    several seeds: within 0.04 %; the rest is fourth order).  For this model the
    binning error is at most 1.5e-3 of the value, median 2.4e-5.  With samples
    scattered at random within cells the first-order term does not cancel and
    the error grows to the model's variation over a cell (up to about 13 % near
    this GGX lobe with one random sample per cell).
    """
    model = brdf.get("lambert+ggx")
    params = {"rho": [0.6, 0.35, 0.2], "alpha": 0.3, "f0": 0.04}
    rng = np.random.default_rng(3)
    candidates = np.sort(rng.choice(N_CELLS, 12000, replace=False))
    lower, upper = bin_box(*(i[candidates] for i in cell_indices()))
    centre = 0.5 * (lower + upper)
    delta = 0.25 * (upper - lower)
    corners = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], float)
    points = centre[None] + corners[:, :, None] * delta[None]  # (8, 3, candidates)
    wi, wo = directions(points[:, 0], points[:, 1], points[:, 2])
    wi_c, wo_c = directions(*centre)
    clear = (np.minimum(wi[..., 2], wo[..., 2]).min(axis=0) > 0.02) & (
        np.minimum(wi_c[:, 2], wo_c[:, 2]) > 0.02
    )
    cells = np.sort(rng.choice(np.flatnonzero(clear), 4000, replace=False))  # in flat order
    k = len(cells)
    phi_h = rng.uniform(0.0, 2.0 * math.pi, (8, k))
    wi, wo = directions(points[:, 0, cells], points[:, 1, cells], points[:, 2, cells], phi_h)
    swap = (rng.random((8, k)) < 0.5)[..., None]
    wi, wo = np.where(swap, wo, wi).reshape(-1, 3), np.where(swap, wi, wo).reshape(-1, 3)
    values = model.eval(wi, wo, params)
    samples = BRDFSamples(wi=wi, wo=wo, value=values, channels=("r", "g", "b"))

    result = export_merl(samples, tmp_path / "model.binary")
    back = import_merl(tmp_path / "model.binary")

    assert (result.samples, result.cells) == (8 * k, k)
    assert len(back) == k  # every cell filled, and no other
    np.testing.assert_allclose(back.wi, wi_c[cells], rtol=0, atol=1e-12)  # in flat cell order
    np.testing.assert_allclose(back.wo, wo_c[cells], rtol=0, atol=1e-12)
    cell_means = values.reshape(8, k, 3).mean(axis=0)
    np.testing.assert_allclose(back.value, cell_means, rtol=1e-14, atol=0)

    at_centre = model.eval(wi_c[cells], wo_c[cells], params)
    terms = []  # 1/2 f_jj delta_j^2 along theta_h, theta_d, phi_d, from second differences
    for j in range(3):
        step = np.zeros((3, 1))
        step[j] = 1.0
        plus = centre[:, cells] + step * delta[:, cells]
        minus = centre[:, cells] - step * delta[:, cells]
        terms.append(
            0.5
            * (
                model.eval(*directions(*plus), params)
                - 2.0 * at_centre
                + model.eval(*directions(*minus), params)
            )
        )
    predicted = sum(terms)
    size = sum(np.abs(t) for t in terms)
    error = back.value - at_centre
    assert np.all(np.abs(error - predicted) <= 0.02 * size + 1e-12 * at_centre)
    relative = np.abs(error) / at_centre
    assert np.max(relative) < 3e-3
    assert np.median(relative) < 1e-4


# --------------------------------------------------------------------------- conventions


def three_cells() -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Directions at the centres of three cells, and those cells' flat indices."""
    i_h, i_d, i_p = np.array([5, 30, 60]), np.array([10, 20, 5]), np.array([0, 90, 170])
    lower, upper = bin_box(i_h, i_d, i_p)
    wi, wo = directions(*(0.5 * (lower + upper)), phi_h=np.array([0.3, 2.0, 4.0]))
    return wi, wo, [int(p + N_P * (d + N_D * h)) for h, d, p in zip(i_h, i_d, i_p, strict=True)]


def test_empty_cells_are_negative_and_samples_below_the_horizon_are_dropped(tmp_path):
    wi, wo, flat = three_cells()
    below = np.array([[0.0, 0.6, -0.8]])
    samples = BRDFSamples(
        wi=np.vstack([wi, wi[:1]]),
        wo=np.vstack([wo, below]),
        value=[[0.1, 0.2, 0.3], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [9.0, 9.0, 9.0]],
        channels=("r", "g", "b"),
    )
    result = export_merl(samples, tmp_path / "t.binary")
    assert (result.samples, result.cells, result.dropped, result.clipped) == (3, 3, 1, 0)
    _, table = read_table(tmp_path / "t.binary")
    expected = np.array([[0.1, 0.2, 0.3], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]) / SCALE
    np.testing.assert_allclose(table[:, flat].T, expected, rtol=1e-15)
    others = np.ones(N_CELLS, bool)
    others[flat] = False
    assert np.all(table[:, others] == -1.0)


def test_a_negative_cell_mean_is_written_as_zero_and_counted(tmp_path):
    wi, wo, flat = three_cells()
    samples = BRDFSamples(
        wi=np.vstack([wi[:1], wo[:1]]),  # the same cell, once each way round
        wo=np.vstack([wo[:1], wi[:1]]),
        value=[[0.2, -0.3, 0.1], [0.4, 0.1, 0.3]],
        channels=("r", "g", "b"),
    )
    result = export_merl(samples, tmp_path / "dark.binary")
    assert (result.cells, result.clipped) == (1, 1)
    _, table = read_table(tmp_path / "dark.binary")
    np.testing.assert_allclose(table[:, flat[0]], np.array([0.3, 0.0, 0.2]) / SCALE, rtol=1e-15)


def test_channels_go_out_as_r_g_b_whatever_their_order_and_one_channel_as_grey(tmp_path):
    wi, wo, flat = three_cells()
    bgr = BRDFSamples(wi=wi, wo=wo, value=[[3.0, 2.0, 1.0]] * 3, channels=("b", "g", "r"))
    export_merl(bgr, tmp_path / "bgr.binary")
    _, table = read_table(tmp_path / "bgr.binary")
    np.testing.assert_allclose(table[:, flat].T, np.tile([1.0, 2.0, 3.0] / SCALE, (3, 1)))
    grey = BRDFSamples(wi=wi, wo=wo, value=[0.5, 0.5, 0.5])
    export_merl(grey, tmp_path / "grey.binary")
    _, table = read_table(tmp_path / "grey.binary")
    np.testing.assert_allclose(table[:, flat].T, np.tile(0.5 / SCALE, (3, 1)))
    two = BRDFSamples(wi=wi, wo=wo, value=np.ones((3, 2)), channels=("x", "y"))
    with pytest.raises(DataError, match=r"two\.binary: .*accepted: r, g, b"):
        export_merl(two, tmp_path / "two.binary")
    assert not (tmp_path / "two.binary").exists()


def test_an_export_replaces_the_old_file_whole_or_leaves_it(tmp_path):
    wi, wo, _ = three_cells()
    target = tmp_path / "out.binary"
    target.write_bytes(b"old")
    export_merl(BRDFSamples(wi=wi, wo=wo, value=[1.0, 2.0, 3.0]), target)
    assert target.stat().st_size == FILE_SIZE
    with pytest.raises(DataError, match="nowhere"):
        export_merl(BRDFSamples(wi=wi, wo=wo, value=[1.0, 2.0, 3.0]), tmp_path / "nowhere" / "x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.binary"]


# --------------------------------------------------------------------------- bad files


def all_missing() -> np.ndarray:
    return np.full((3, N_CELLS), -1.0)


def nan_table() -> np.ndarray:
    table = all_missing()
    table[2, 7 + N_P * (3 + N_D * 2)] = math.nan
    return table


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (lambda: b"", "0 bytes, too short for a header"),
        (lambda: struct.pack("<2i", 90, 90), "8 bytes, too short for a header"),
        (lambda: merl_bytes(all_missing(), (90, -90, 180)), r"dims \(90, -90, 180\) are not all"),
        (lambda: merl_bytes(all_missing(), (90, 90, 360)), r"dims \(90, 90, 360\); gonio reads"),
        (lambda: merl_bytes(all_missing())[:-8], "truncated"),
        (lambda: merl_bytes(all_missing()) + b"\0" * 8, "trailing bytes"),
        (lambda: merl_bytes(nan_table()), r"cell \(theta_h 2, theta_d 3, phi_d 7\) of channel B"),
    ],
    ids=["empty", "short-header", "negative-dim", "other-dims", "truncated", "trailing", "nan"],
)
def test_a_broken_file_is_one_data_error_naming_it(tmp_path, content, message):
    path = tmp_path / "broken.binary"
    path.write_bytes(content())
    with pytest.raises(DataError, match=message) as caught:
        import_merl(path)
    assert str(caught.value).startswith(str(path))
    assert "\n" not in str(caught.value)


def test_a_missing_file_is_a_data_error_naming_it(tmp_path):
    with pytest.raises(DataError, match=r"absent\.binary: cannot read"):
        import_merl(tmp_path / "absent.binary")
