"""``gonio bench raw`` on a small frame: its figures, its self-check and its CLI (never timings)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from support.cli import REPO, gonio

from gonio import radiometry
from gonio.bench_raw import BLACK, WHITE, bench_raw, synthetic_frame
from gonio.dng import write_dng


def test_bench_raw_json_times_decode_and_the_bracket_against_bare_reads():
    run = gonio(
        "bench", "raw", "--width", "64", "--height", "48", "--repeat", "1", "--json", cwd=REPO
    )
    assert run.returncode == 0, run.stderr
    payload = json.loads(run.stdout)
    assert payload["benchmark"] == "raw"
    assert (payload["width"], payload["height"], payload["bits"], payload["cfa"]) == (
        64,
        48,
        14,
        "RGGB",
    )
    assert payload["max_decode_error"] < 1e-12
    rows = {r["step"]: r for r in payload["rows"]}
    decode = next(
        r for name, r in rows.items() if name.startswith("decode, ") and "1 thread" not in name
    )
    assert decode["baseline"] == "bare read"
    assert decode["target"] == 1.5
    assert decode["ratio"] == pytest.approx(decode["seconds"] / decode["baseline_seconds"])
    bracket = rows["3 decodes + HDR merge"]
    assert bracket["baseline"] == "3 bare reads"
    assert all(r["seconds"] > 0 for r in payload["rows"] if r["seconds"] is not None)
    # the simulated camera's render, against the bare BRDF evaluation of as many pairs
    render = rows["simulated camera render (one ROI)"]
    assert render["baseline"] == "BRDF eval of its pairs"
    assert render["seconds"] > render["baseline_seconds"] > 0
    assert payload["render_mp_per_s"] == pytest.approx(
        float(render["note"].split(" MP/s")[0]), rel=0.06
    )


def test_bench_raw_prints_a_table_and_refuses_odd_sizes_in_one_line():
    run = gonio("bench", "raw", "--width", "64", "--height", "48", "--repeat", "1", cwd=REPO)
    assert run.returncode == 0, run.stderr
    assert "bare read" in run.stdout
    assert "simulated camera render" in run.stdout
    odd = gonio("bench", "raw", "--width", "65", "--height", "48")
    assert odd.returncode == 2
    assert odd.stderr.strip().count("\n") == 0
    assert "even" in odd.stderr


def test_the_bench_frame_is_a_plausible_14_bit_exposure_that_decodes_to_its_definition(tmp_path):
    rng = np.random.default_rng(0)
    long = synthetic_frame(96, 128, 1.0, rng)
    short = synthetic_frame(96, 128, 1.0 / 64.0, rng)
    assert long.dtype == np.uint16
    assert long.max() == WHITE
    assert short.max() < WHITE
    assert short.min() >= 0
    path = write_dng(
        tmp_path / "f.dng", long, cfa="RGGB", black_level=BLACK, white_level=WHITE, camera_model="t"
    )
    image = radiometry.decode(path)
    assert image.saturated.any()
    assert not image.saturated.all()
    red = (long[0::2, 0::2] - BLACK[0]) / (WHITE - BLACK[0])
    np.testing.assert_allclose(image.rgb[..., 0], red, rtol=0, atol=1e-15)


def test_bench_raw_refuses_sizes_libraw_would_reject():
    with pytest.raises(ValueError, match="even and >= 22"):
        bench_raw(20, 48, 1)
