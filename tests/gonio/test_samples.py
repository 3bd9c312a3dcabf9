"""BRDFSamples and the sample interchange CSV, as specified in DESIGN.md."""

from __future__ import annotations

import math
import os
import resource
import signal
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gonio.errors import DataError
from gonio.samples import (
    BRDFSamples,
    concat,
    csv_columns,
    default_channels,
    read_csv,
    write_csv,
)

RNG_SEED = 20240611


def random_samples(
    n: int = 50, channels: tuple[str, ...] = ("r", "g", "b"), sigma: bool = True, seed: int = 0
) -> BRDFSamples:
    """Samples over the whole sphere (both hemispheres), with negative values too."""
    rng = np.random.default_rng(RNG_SEED + seed)
    wi = rng.normal(size=(n, 3))
    wo = rng.normal(size=(n, 3))
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    value = rng.normal(0.3, 0.5, size=(n, len(channels))) * 10.0 ** rng.uniform(-8, 3, (n, 1))
    return BRDFSamples(
        wi=wi,
        wo=wo,
        value=value,
        sigma=np.abs(value) * 0.01 + 1e-300 if sigma else None,
        pose=rng.integers(0, 40, size=n),
        channels=channels,
    )


def write_text(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


HEADER_RGB = "theta_i,phi_i,theta_o,phi_o,f_r,f_g,f_b"
ROW_RGB = "30,0,45,180,0.1,0.2,0.3"


# --------------------------------------------------------------------------- construction


def test_arrays_are_converted_copied_and_read_only() -> None:
    wi = np.array([[0.0, 0.0, 1.0]], dtype=np.float32)
    value = [[1, 2, 3]]
    samples = BRDFSamples(wi=wi, wo=wi, value=value, pose=[7])
    assert samples.wi.dtype == np.float64
    assert samples.value.dtype == np.float64
    assert samples.pose.dtype == np.int64
    wi[0, 2] = 5.0
    assert samples.wi[0, 2] == 1.0
    for array in (samples.wi, samples.wo, samples.value, samples.pose):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 0


def test_defaults_are_pose_zero_and_channel_names_by_count() -> None:
    up = np.tile([0.0, 0.0, 1.0], (4, 1))
    mono = BRDFSamples(wi=up, wo=up, value=np.ones(4))
    assert mono.value.shape == (4, 1)
    assert mono.channels == ("f",)
    assert mono.pose.tolist() == [0, 0, 0, 0]
    assert not mono.has_sigma
    assert BRDFSamples(wi=up, wo=up, value=np.ones((4, 3))).channels == ("r", "g", "b")
    assert BRDFSamples(wi=up, wo=up, value=np.ones((4, 2))).channels == ("c0", "c1")
    assert default_channels(5) == ("c0", "c1", "c2", "c3", "c4")
    assert len(mono) == 4
    assert mono.n_channels == 1


def test_negative_values_are_allowed() -> None:
    up = np.array([[0.0, 0.0, 1.0]])
    assert BRDFSamples(wi=up, wo=up, value=[-0.01]).value[0, 0] == -0.01


@pytest.mark.parametrize("field", ["wi", "wo", "value", "sigma"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_entries_name_the_field_and_first_bad_row(field: str, bad: float) -> None:
    arrays = {
        "wi": np.tile([0.0, 0.0, 1.0], (5, 1)),
        "wo": np.tile([0.0, 1.0, 0.0], (5, 1)),
        "value": np.ones((5, 3)),
        "sigma": np.ones((5, 3)),
    }
    arrays[field][3, 1] = bad
    arrays[field][4, 0] = bad
    with pytest.raises(DataError, match=rf"BRDFSamples\.{field}: row 3 is not finite"):
        BRDFSamples(**arrays)


def test_directions_must_be_unit_vectors_within_1e_6() -> None:
    wi = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0 + 5e-7]])
    BRDFSamples(wi=wi, wo=wi, value=[1.0, 1.0])
    wo = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0 + 2e-6]])
    with pytest.raises(DataError, match=r"BRDFSamples\.wo: row 1 .*unit vectors"):
        BRDFSamples(wi=wi, wo=wo, value=[1.0, 1.0])


def test_negative_sigma_is_rejected() -> None:
    up = np.tile([0.0, 0.0, 1.0], (2, 1))
    with pytest.raises(DataError, match=r"BRDFSamples\.sigma: row 1 is negative"):
        BRDFSamples(wi=up, wo=up, value=[1.0, 1.0], sigma=[0.0, -1e-9])


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"wi": np.zeros((2, 2))}, r"wi: expected shape \(N, 3\)"),
        ({"wo": np.tile([0.0, 0.0, 1.0], (3, 1))}, r"wo: expected shape \(2, 3\)"),
        ({"value": np.ones((3, 1))}, r"value: expected shape \(2, C\)"),
        ({"value": np.ones((2, 0))}, r"value: expected shape \(2, C\) with C >= 1"),
        ({"sigma": np.ones((2, 2))}, r"sigma: expected shape \(2, 1\)"),
        ({"pose": [0, 1, 2]}, r"pose: expected shape \(2,\)"),
        ({"pose": [0, -1]}, r"pose: row 1 is -1; pose indices must be >= 0"),
        ({"pose": [0.0, 1.5]}, r"pose: expected non-negative integer"),
        ({"channels": ("r", "g")}, r"channels: expected 1 names"),
        ({"channels": "f"}, r"channels: expected a sequence of channel names"),
        ({"channels": ("",)}, r"channels: each name must be a non-empty string"),
        ({"channels": ("a,b",)}, r"channels: each name must be .*without commas"),
    ],
)
def test_inconsistent_arrays_are_rejected(changes: dict, message: str) -> None:
    up = np.tile([0.0, 0.0, 1.0], (2, 1))
    arguments = {"wi": up, "wo": up, "value": np.ones((2, 1))} | changes
    with pytest.raises(DataError, match=message):
        BRDFSamples(**arguments)


def test_channel_names_must_be_unique() -> None:
    up = np.tile([0.0, 0.0, 1.0], (2, 1))
    with pytest.raises(DataError, match="must be unique"):
        BRDFSamples(wi=up, wo=up, value=np.ones((2, 2)), channels=("r", "r"))


def test_equality_compares_every_array() -> None:
    a = random_samples(seed=1)
    assert a == random_samples(seed=1)
    assert a != random_samples(seed=2)
    assert a != a.select_channels(["r", "g"])
    assert a != BRDFSamples(a.wi, a.wo, a.value, None, a.pose, a.channels)


# --------------------------------------------------------------------------- angles

component = st.floats(min_value=-1e6, max_value=1e6)
polar = st.floats(min_value=1e-6, max_value=np.pi - 1e-6)
azimuth = st.floats(min_value=0.0, max_value=2 * np.pi, exclude_max=True)


def circular_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(np.angle(np.exp(1j * (a - b))))


@given(
    st.lists(st.tuples(polar, azimuth, polar, azimuth), min_size=1, max_size=20),
)
def test_angles_round_trip_through_directions(rows: list[tuple[float, ...]]) -> None:
    ti, pi, to, po = (np.array(column) for column in zip(*rows, strict=True))
    samples = BRDFSamples.from_angles(ti, pi, to, po, np.ones(len(rows)))
    back = samples.angles()
    np.testing.assert_allclose(back[0], ti, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back[2], to, rtol=0, atol=1e-12)
    # The azimuth is only defined up to 2 pi, and poorly near the poles.
    assert np.all(circular_difference(back[1], pi) * np.sin(ti) < 1e-12)
    assert np.all(circular_difference(back[3], po) * np.sin(to) < 1e-12)


@given(
    st.lists(
        st.tuples(component, component, component).filter(lambda v: math.hypot(*v) > 1e-100),
        min_size=1,
        max_size=20,
    )
)
def test_directions_round_trip_through_angles_everywhere(vectors: list) -> None:
    v = np.array(vectors, dtype=np.float64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    samples = BRDFSamples(wi=v, wo=v[::-1], value=np.zeros(len(v)))
    theta_i, phi_i, theta_o, phi_o = samples.angles()
    assert np.all((theta_i >= 0) & (theta_i <= np.pi))
    assert np.all((phi_i >= 0) & (phi_i < 2 * np.pi))
    assert not np.signbit(phi_i).any()
    again = BRDFSamples.from_angles(theta_i, phi_i, theta_o, phi_o, np.zeros(len(v)))
    np.testing.assert_allclose(again.wi, samples.wi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(again.wo, samples.wo, rtol=0, atol=1e-12)


def test_angles_at_the_poles_and_on_the_seam() -> None:
    wi = np.array(
        [
            [0.0, 0.0, 1.0],  # north pole
            [0.0, 0.0, -1.0],  # south pole
            [1.0, -0.0, 0.0],  # phi = -0.0 must come back as +0.0
            [1.0, -1e-300, 0.0],  # phi just below 2 pi must fold to 0, not reach 2 pi
            [-1.0, -0.0, 0.0],  # phi = -pi must come back as pi
            [0.0, -1.0, 0.0],
        ]
    )
    theta, phi, _, _ = BRDFSamples(wi=wi, wo=wi, value=np.ones(6)).angles()
    np.testing.assert_array_equal(theta, [0.0, np.pi, np.pi / 2, np.pi / 2, np.pi / 2, np.pi / 2])
    np.testing.assert_array_equal(phi, [0.0, 0.0, 0.0, 0.0, np.pi, 1.5 * np.pi])
    assert not np.signbit(phi).any()


def test_from_angles_takes_radians_and_broadcasts() -> None:
    samples = BRDFSamples.from_angles(np.pi / 2, [0.0, np.pi / 2], 0.0, 0.0, [1.0, 2.0])
    np.testing.assert_allclose(samples.wi, [[1, 0, 0], [0, 1, 0]], atol=1e-15)
    np.testing.assert_allclose(samples.wo, [[0, 0, 1], [0, 0, 1]], atol=1e-15)
    assert samples.value.shape == (2, 1)


def test_from_angles_names_a_non_finite_angle() -> None:
    with pytest.raises(DataError, match=r"phi_o: row 1 is not finite"):
        BRDFSamples.from_angles([0, 0], [0, 0], [0, 0], [0, np.nan], [1, 1])


# --------------------------------------------------------------------------- selection


def test_filter_by_mask_indices_and_slice_agree() -> None:
    samples = random_samples(n=10)
    mask = np.zeros(10, dtype=bool)
    mask[[2, 5, 7]] = True
    by_mask = samples.filter(mask)
    assert by_mask == samples.filter([2, 5, 7])
    assert by_mask == samples[[2, 5, 7]]
    assert by_mask == samples[mask]
    assert samples[2:8:3] == samples.filter([2, 5])
    assert samples[-1] == samples.filter([9])
    assert len(by_mask) == 3
    np.testing.assert_array_equal(by_mask.value, samples.value[[2, 5, 7]])
    np.testing.assert_array_equal(by_mask.sigma, samples.sigma[[2, 5, 7]])
    np.testing.assert_array_equal(by_mask.pose, samples.pose[[2, 5, 7]])
    assert by_mask.channels == samples.channels


def test_filter_to_nothing_gives_empty_samples() -> None:
    samples = random_samples(n=4)
    empty = samples.filter(np.zeros(4, dtype=bool))
    assert len(empty) == 0
    assert empty.value.shape == (0, 3)
    assert len(samples.filter([])) == 0


def test_filter_rejects_a_mask_of_the_wrong_length_and_out_of_range_indices() -> None:
    samples = random_samples(n=4)
    with pytest.raises(DataError, match=r"mask must have shape \(4,\)"):
        samples.filter(np.ones(5, dtype=bool))
    with pytest.raises(DataError, match=r"index 4 is out of range for 4 samples"):
        samples.filter([0, 4])
    with pytest.raises(DataError, match="expected a boolean mask"):
        samples.filter([0.5])


def test_select_channels_reorders_values_and_sigma() -> None:
    samples = random_samples(n=6)
    picked = samples.select_channels(["b", "r"])
    assert picked.channels == ("b", "r")
    np.testing.assert_array_equal(picked.value, samples.value[:, [2, 0]])
    np.testing.assert_array_equal(picked.sigma, samples.sigma[:, [2, 0]])
    assert samples.select_channels("g").channels == ("g",)


def test_select_channels_names_the_accepted_channels() -> None:
    with pytest.raises(DataError, match=r"unknown channel 'x'; accepted: r, g, b"):
        random_samples().select_channels(["r", "x"])


def test_concat_appends_in_order_and_keeps_poses() -> None:
    a, b, c = random_samples(n=3, seed=1), random_samples(n=4, seed=2), random_samples(n=0)
    joined = concat(a, b, c)
    assert len(joined) == 7
    np.testing.assert_array_equal(joined.value, np.vstack([a.value, b.value]))
    np.testing.assert_array_equal(joined.sigma, np.vstack([a.sigma, b.sigma]))
    np.testing.assert_array_equal(joined.pose, np.concatenate([a.pose, b.pose]))
    assert BRDFSamples.concat(a, b, c) == joined
    assert concat([a, b, c]) == joined
    assert joined[:3] == a


def test_concat_refuses_differing_channels() -> None:
    a = random_samples(channels=("r", "g", "b"))
    b = random_samples(channels=("b", "g", "r"))
    with pytest.raises(DataError, match=r"input 1 has channels \('b', 'g', 'r'\)"):
        concat(a, b)


def test_concat_refuses_to_mix_known_and_unknown_sigma() -> None:
    with pytest.raises(DataError, match="cannot mix samples with and without sigma"):
        concat(random_samples(sigma=True), random_samples(sigma=False))


def test_concat_of_nothing_is_an_error() -> None:
    with pytest.raises(DataError, match="at least one"):
        concat()
    with pytest.raises(DataError, match="at least one"):
        BRDFSamples.concat()


# --------------------------------------------------------------------------- CSV


@pytest.mark.parametrize(
    ("channels", "sigma"),
    [(("r", "g", "b"), True), (("r", "g", "b"), False), (("f",), True), (("f",), False)],
)
def test_csv_round_trip_keeps_every_value_exactly(
    tmp_path: Path, channels: tuple[str, ...], sigma: bool
) -> None:
    samples = random_samples(n=200, channels=channels, sigma=sigma)
    path = tmp_path / "samples.csv"
    write_csv(samples, path)
    back = read_csv(path)
    assert back.channels == channels
    assert back.has_sigma == sigma
    np.testing.assert_array_equal(back.value, samples.value)
    if sigma:
        np.testing.assert_array_equal(back.sigma, samples.sigma)
    np.testing.assert_array_equal(back.pose, samples.pose)
    # Directions pass through degrees, so they come back to within rounding.
    np.testing.assert_allclose(back.wi, samples.wi, rtol=0, atol=1e-14)
    np.testing.assert_allclose(back.wo, samples.wo, rtol=0, atol=1e-14)
    # A second trip through the file still keeps values and poses exactly.
    back.to_csv(tmp_path / "again.csv")
    again = BRDFSamples.read_csv(tmp_path / "again.csv")
    np.testing.assert_array_equal(again.value, samples.value)
    np.testing.assert_array_equal(again.pose, samples.pose)


def test_csv_round_trip_of_empty_samples(tmp_path: Path) -> None:
    empty = random_samples(n=0)
    write_csv(empty, tmp_path / "empty.csv")
    back = read_csv(tmp_path / "empty.csv")
    assert len(back) == 0
    assert back.channels == ("r", "g", "b")
    assert back.has_sigma


def test_csv_header_text_is_the_public_contract(tmp_path: Path) -> None:
    cases = {
        (("r", "g", "b"), True): (
            "theta_i,phi_i,theta_o,phi_o,f_r,f_g,f_b,sigma_r,sigma_g,sigma_b,pose"
        ),
        (("r", "g", "b"), False): "theta_i,phi_i,theta_o,phi_o,f_r,f_g,f_b,pose",
        (("f",), True): "theta_i,phi_i,theta_o,phi_o,f,sigma,pose",
        (("f",), False): "theta_i,phi_i,theta_o,phi_o,f,pose",
        (("y",), False): "theta_i,phi_i,theta_o,phi_o,f_y,pose",
    }
    for (channels, sigma), header in cases.items():
        path = tmp_path / "h.csv"
        random_samples(n=2, channels=channels, sigma=sigma).to_csv(path)
        assert path.read_text().splitlines()[0] == header
        assert ",".join(csv_columns(channels, sigma)) == header


def test_csv_angles_are_degrees_and_values_per_steradian(tmp_path: Path) -> None:
    samples = BRDFSamples.from_angles(
        np.radians([30.0]), np.radians([90.0]), np.radians([60.0]), np.radians([270.0]), [0.25]
    )
    samples.to_csv(tmp_path / "d.csv")
    row = (tmp_path / "d.csv").read_text().splitlines()[1].split(",")
    np.testing.assert_allclose([float(x) for x in row[:4]], [30.0, 90.0, 60.0, 270.0], atol=1e-12)
    assert row[4:] == ["0.25", "0"]


def test_csv_reader_skips_comments_and_blank_lines_and_defaults_pose(tmp_path: Path) -> None:
    path = write_text(
        tmp_path / "c.csv",
        "# exported by hand\n\n  # indented comment\n"
        "theta_i,phi_i,theta_o,phi_o,f\n\n30,0,45,180,0.5\r\n# mid-file\n10,20,30,40,-0.01\n",
    )
    samples = read_csv(path)
    assert samples.channels == ("f",)
    np.testing.assert_array_equal(samples.value[:, 0], [0.5, -0.01])
    assert samples.pose.tolist() == [0, 0]
    np.testing.assert_allclose(np.degrees(samples.angles()[2]), [45.0, 30.0])


def test_csv_reader_accepts_any_finite_phi(tmp_path: Path) -> None:
    path = write_text(tmp_path / "p.csv", "theta_i,phi_i,theta_o,phi_o,f\n90,-90,90,450,1\n")
    _, phi_i, _, phi_o = read_csv(path).angles()
    np.testing.assert_allclose(np.degrees([phi_i[0], phi_o[0]]), [270.0, 90.0])


@pytest.mark.parametrize(
    ("text", "line", "message"),
    [
        ("", None, "no header line"),
        ("# only a comment\n\n", None, "no header line"),
        ("theta_i,phi_i,theta_o,f\n", 1, "must start with theta_i,phi_i,theta_o,phi_o"),
        ("phi_i,theta_i,theta_o,phi_o,f\n", 1, "must start with theta_i,phi_i,theta_o,phi_o"),
        ("theta_i,phi_i,theta_o,phi_o\n", 1, "no value column"),
        ("theta_i,phi_i,theta_o,phi_o,pose,f\n", 1, "no value column"),
        ("# c\ntheta_i,phi_i,theta_o,phi_o,f_r,f_g,sigma_g,sigma_r\n", 2, "sigma_r,sigma_g"),
        ("theta_i,phi_i,theta_o,phi_o,f_r,f_g,sigma_r\n", 1, "sigma_r,sigma_g"),
        ("theta_i,phi_i,theta_o,phi_o,f,sigma_f\n", 1, "uncertainty columns sigma,"),
        ("theta_i,phi_i,theta_o,phi_o,f,pose,sigma\n", 1, "uncertainty columns sigma,"),
        ("theta_i,phi_i,theta_o,phi_o,f,f_r\n", 1, "uncertainty columns"),
        ("theta_i,phi_i,theta_o,phi_o,f_r,f_r\n", 1, "bad channel names"),
        (f"{HEADER_RGB}\n{ROW_RGB}\n30,0,45,180,0.1,0.2\n", 3, "expected 7 comma-separated"),
        (f"{HEADER_RGB}\n{ROW_RGB},0\n", 2, "expected 7 comma-separated values"),
        (f"{HEADER_RGB}\n\n30,0,45,180,0.1,abc,0.3\n", 3, "column f_g is 'abc'; expected a"),
        (f"{HEADER_RGB}\n30,0,45,180,0.1,,0.3\n", 2, "column f_g is ''; expected a finite"),
        (f"{HEADER_RGB}\n{ROW_RGB}\n30,0,45,180,nan,0.2,0.3\n", 3, "column f_r is 'nan'"),
        (f"{HEADER_RGB}\n30,0,45,inf,0.1,0.2,0.3\n", 2, "column phi_o is 'inf'"),
        (f"{HEADER_RGB}\n30,0,45,0,1e400,0.2,0.3\n", 2, "column f_r is '1e400'"),
        (f"{HEADER_RGB}\n180.5,0,45,0,0.1,0.2,0.3\n", 2, r"theta_i is '180.5'; .*\[0, 180\]"),
        (f"{HEADER_RGB}\n{ROW_RGB}\n30,0,-1,0,0.1,0.2,0.3\n", 3, "column theta_o is '-1'"),
        ("theta_i,phi_i,theta_o,phi_o,f,sigma\n1,2,3,4,5,-0.5\n", 2, "sigma is '-0.5'; expected"),
        ("theta_i,phi_i,theta_o,phi_o,f,pose\n1,2,3,4,5,1.5\n", 2, "pose is '1.5'; expected a"),
        ("theta_i,phi_i,theta_o,phi_o,f,pose\n1,2,3,4,5,1\n1,2,3,4,5,-1\n", 3, "pose is '-1'"),
    ],
)
def test_malformed_csv_names_the_file_and_line(
    tmp_path: Path, text: str, line: int | None, message: str
) -> None:
    path = write_text(tmp_path / "bad.csv", text)
    with pytest.raises(DataError, match=message) as caught:
        read_csv(path)
    text_of_error = str(caught.value)
    assert "\n" not in text_of_error
    where = f"{path}:{line}: " if line is not None else f"{path}: "
    assert text_of_error.startswith(where)
    assert "expected" in text_of_error


def test_bad_header_message_shows_the_accepted_header(tmp_path: Path) -> None:
    path = write_text(tmp_path / "bad.csv", "theta,phi,f\n")
    with pytest.raises(DataError) as caught:
        read_csv(path)
    assert "theta_i,phi_i,theta_o,phi_o,f_r,f_g,f_b,sigma_r,sigma_g,sigma_b,pose" in str(
        caught.value
    )
    assert "'theta,phi,f'" in str(caught.value)


def test_missing_csv_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"nope\.csv: cannot read samples CSV"):
        read_csv(tmp_path / "nope.csv")


def test_non_utf8_csv_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "bin.csv"
    path.write_bytes(b"theta_i,phi_i,theta_o,phi_o,f\n1,2,3,4,\xff\n")
    with pytest.raises(DataError, match=r"bin\.csv:2: not UTF-8"):
        read_csv(path)


def leftovers(directory: Path, keep: set[str]) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name not in keep)


def test_failed_replace_leaves_no_temporary_file(tmp_path: Path) -> None:
    # The target is a non-empty directory, so the final rename must fail after
    # the temporary file has been written in full.
    target = tmp_path / "out.csv"
    target.mkdir()
    (target / "keep").write_text("x")
    with pytest.raises(DataError, match=r"out\.csv: cannot write samples CSV"):
        write_csv(random_samples(), target)
    assert leftovers(tmp_path, {"out.csv"}) == []
    assert (target / "keep").read_text() == "x"


def test_failed_write_does_not_clobber_the_existing_file(tmp_path: Path) -> None:
    target = tmp_path / "out.csv"
    random_samples(n=3, seed=5).to_csv(target)
    before = target.read_bytes()
    big = random_samples(n=5000)
    # A real short write: the process may not write files larger than 8 KiB.
    old_limit = resource.getrlimit(resource.RLIMIT_FSIZE)
    old_handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (8192, old_limit[1]))
    try:
        with pytest.raises(DataError, match=r"out\.csv: cannot write samples CSV"):
            write_csv(big, target)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, old_limit)
        signal.signal(signal.SIGXFSZ, old_handler)
    assert target.read_bytes() == before
    assert leftovers(tmp_path, {"out.csv"}) == []
    write_csv(big, target)  # and with room to write, it works
    assert read_csv(target).value.shape == (5000, 3)


def test_write_into_a_missing_directory_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"missing/out\.csv: cannot write samples CSV"):
        write_csv(random_samples(), tmp_path / "missing" / "out.csv")


def test_written_file_has_ordinary_permissions(tmp_path: Path) -> None:
    path = tmp_path / "perm.csv"
    random_samples(n=2).to_csv(path)
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask
