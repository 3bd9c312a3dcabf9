"""``gonio bench raw``: what turning RAW files into radiance costs, against a bare read.

For a synthetic 24-megapixel (6000 x 4000 by default), 14-bit RGGB DNG written
with :mod:`gonio.dng`, in the same run:

* the **baseline**: a bare ``rawpy.imread(...)`` of the file and a copy of its
  ``raw_image_visible`` (LibRaw reading and unpacking the file, nothing else);
* :func:`gonio.radiometry.decode` (2x2 superpixels, black, white, saturation),
  with its worker threads and with one thread; target: within 1.5x of the
  baseline;
* decode + HDR merge of a 3-frame bracket (1, 1/8, 1/64 of the exposure),
  against three bare reads; and the merge alone;
* the render throughput of the simulated camera, in megapixels of region of
  interest per second, against the bare BRDF evaluation of as many direction
  pairs (:func:`render_throughput`).

Decisions
---------
* The data are synthesised here with numpy: a smooth scene between 2 % and
  80 % of full scale with a highlight that saturates the longest frame,
  Gaussian shot and read noise, per-colour black levels (R 512, G 500, B 520).
* Before timing, decode's output is checked against the superpixels computed
  directly from the array written to the file (to 1e-12): a fast wrong answer
  is not a benchmark figure.
* Each figure is the best of ``repeat`` timings, interleaved with its baseline
  so both see the same machine load.  The files live in a temporary directory
  (in the page cache after the first read, as a file just written by a camera
  usually is) and are removed afterwards.
"""

from __future__ import annotations

import importlib
import math
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rawpy

from gonio import radiometry
from gonio.calibration import SensorModel
from gonio.dng import MIN_SIZE, write_dng

__all__ = [
    "RawBench",
    "RawRow",
    "RenderFigures",
    "bench_raw",
    "render_throughput",
    "synthetic_frame",
]

BITS = 14
WHITE = 2**BITS - 1
BLACK = (512, 500, 520)  # R, G, B
GAIN_E = 20000.0  # electrons per full scale at ISO 100
READ_NOISE_E = 3.0
BRACKET = (1.0, 1.0 / 8.0, 1.0 / 64.0)  # relative exposure times
DECODE_TARGET = 1.5


@dataclass(frozen=True)
class RawRow:
    """One timed step.

    Attributes
    ----------
    step:
        What was timed.
    seconds:
        Best wall-clock time, s (None: not measured).
    baseline:
        What it is compared with ('' for nothing).
    baseline_seconds:
        The baseline's best time, s (None without one).
    target:
        The ratio it should stay within (None: no target).
    note:
        Extra figures or why it is not measured.
    """

    step: str
    seconds: float | None
    baseline: str = ""
    baseline_seconds: float | None = None
    target: float | None = None
    note: str = ""

    @property
    def ratio(self) -> float | None:
        """seconds / baseline_seconds."""
        if self.seconds is None or self.baseline_seconds is None:
            return None
        return self.seconds / self.baseline_seconds

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["ratio"] = self.ratio
        return out


@dataclass(frozen=True)
class RawBench:
    """The figures of one ``gonio bench raw`` run."""

    width: int
    height: int
    bits: int
    cfa: str
    repeat: int
    workers: int
    file_mb: float
    max_decode_error: float
    rows: list[RawRow] = field(default_factory=list)
    render_mp_per_s: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "benchmark": "raw",
            "width": self.width,
            "height": self.height,
            "megapixels": self.width * self.height / 1e6,
            "bits": self.bits,
            "cfa": self.cfa,
            "repeat": self.repeat,
            "workers": self.workers,
            "file_mb": self.file_mb,
            "max_decode_error": self.max_decode_error,
            "rows": [r.as_dict() for r in self.rows],
            "render_mp_per_s": self.render_mp_per_s,
        }


@dataclass(frozen=True)
class RenderFigures:
    """The simulated camera's render of one region of interest, best of a few poses' runs."""

    render_s: float
    eval_s: float
    roi_mp: float

    @property
    def mp_per_s(self) -> float:
        return self.roi_mp / self.render_s


def render_throughput(
    scene: str | os.PathLike[str] = "configs/scenes/plastic.toml",
    rig: str | os.PathLike[str] = "configs/rigs/sim.toml",
    repeat: int = 3,
) -> RenderFigures | None:
    """Render throughput of the simulated camera, against the bare BRDF evaluation inside it.

    Renders the region of interest of a shipped scene at three poses (the
    simulator is loaded by name, as :mod:`gonio.connect` does: ``gonio`` never
    imports ``sim/``) and times ``model.eval`` on as many direction pairs as the
    region has photosites: the ratio is what the lens model, near-field
    geometry and falloff add to the BRDF itself.  None when the scene or rig
    file is not there (the benchmark is run from the project's folder).
    """
    scene_path, rig_path = Path(scene), Path(rig)
    if not (scene_path.is_file() and rig_path.is_file()):
        return None
    from gonio.rig import Rig

    sim_scene = importlib.import_module("sim.scene")
    sim_render = importlib.import_module("sim.render")
    loaded = sim_scene.load_scene(scene_path)
    kinematics = Rig.from_toml(rig_path)
    poses = (
        {"sample_yaw": 0.3, "light_pitch": 0.5, "camera_yaw": 2.6, "camera_pitch": 0.4},
        {"sample_yaw": -1.0, "light_pitch": 0.9, "camera_yaw": 1.0, "camera_pitch": 0.2},
        {"sample_yaw": 2.0, "light_pitch": 0.2, "camera_yaw": -2.0, "camera_pitch": 1.1},
    )
    render_s = eval_s = photosites = 0.0
    rng = np.random.default_rng(0)
    for pose in poses:
        rotation, centre = kinematics.camera_pose(pose)
        light = kinematics.forward(pose).light_pos
        best = math.inf
        region = None
        for _ in range(repeat):
            t = time.perf_counter()
            region, _ = sim_render.render(loaded, rotation, centre, light)
            best = min(best, time.perf_counter() - t)
        n = int(region.size) if region is not None else 0
        wi = rng.normal(size=(n, 3))
        wi[:, 2] = np.abs(wi[:, 2])
        wi /= np.linalg.norm(wi, axis=1, keepdims=True)
        wo = wi[::-1].copy()
        params = {k: (v[0] if isinstance(v, tuple) else v) for k, v in loaded.params.items()}
        best_eval = math.inf
        for _ in range(repeat):
            t = time.perf_counter()
            loaded.model.eval(wi, wo, params)
            best_eval = min(best_eval, time.perf_counter() - t)
        render_s += best
        eval_s += best_eval
        photosites += n
    return RenderFigures(render_s / 3, eval_s / 3, photosites / 3 / 1e6)


def synthetic_frame(
    height: int, width: int, relative_exposure: float, rng: np.random.Generator
) -> np.ndarray:
    """A plausible 14-bit RGGB frame, uint16 DN: smooth scene, a highlight, shot and read noise.

    Parameters
    ----------
    height, width:
        Photosites (even, at least 22).
    relative_exposure:
        Exposure relative to the bracket's longest frame (1 for it).
    rng:
        The noise generator.
    """
    y = np.linspace(0.0, 1.0, height // 2, dtype=np.float32)[:, None]
    x = np.linspace(0.0, 1.0, width // 2, dtype=np.float32)[None, :]
    base = 0.02 + 0.78 * (0.5 + 0.5 * np.sin(4.0 * x + 2.5 * y))
    highlight = 6.0 * np.exp(-((x - 0.6) ** 2 + (y - 0.4) ** 2) / 0.005)
    scene = (base + highlight) * np.float32(relative_exposure)  # per superpixel
    signal = np.repeat(np.repeat(scene, 2, axis=0), 2, axis=1)
    colour = np.array([[0, 1], [1, 2]])  # RGGB
    tint = np.array([1.0, 0.9, 0.7], dtype=np.float32)
    black = np.array(BLACK, dtype=np.float32)
    tint_map = np.tile(tint[colour], (height // 2, width // 2))
    black_map = np.tile(black[colour], (height // 2, width // 2))
    s = signal * tint_map
    noise = np.sqrt(s / GAIN_E + (READ_NOISE_E / GAIN_E) ** 2).astype(np.float32)
    s = s + noise * rng.standard_normal((height, width), dtype=np.float32)
    dn = np.rint(black_map + s * (WHITE - black_map))
    return np.clip(dn, 0, WHITE).astype(np.uint16)


def _expected_superpixels(dn: np.ndarray) -> np.ndarray:
    """The superpixels of an RGGB frame, straight from the definition (for the check)."""
    r = (dn[0::2, 0::2] - BLACK[0]) / (WHITE - BLACK[0])
    g = ((dn[0::2, 1::2].astype(np.float64) + dn[1::2, 0::2]) / 2 - BLACK[1]) / (WHITE - BLACK[1])
    b = (dn[1::2, 1::2] - BLACK[2]) / (WHITE - BLACK[2])
    return np.stack([r, g, b], axis=-1)


def _best(fn: Callable[[], object], repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def _bare_read(path: Path) -> np.ndarray:
    with rawpy.imread(str(path)) as raw:
        return raw.raw_image_visible.copy()  # type: ignore[no-any-return]


def bench_raw(
    width: int = 6000,
    height: int = 4000,
    repeat: int = 3,
    progress: Callable[[str], None] = lambda _: None,
) -> RawBench:
    """Run the benchmark (see the module docstring).

    Parameters
    ----------
    width, height:
        Photosites of the synthetic frames (even, at least 22).
    repeat:
        Timings per step; the best is kept.
    progress:
        Called with the name of each step as it starts.
    """
    if width < MIN_SIZE or height < MIN_SIZE or width % 2 or height % 2:
        raise ValueError(f"width and height must be even and >= {MIN_SIZE}, got {width} x {height}")
    rng = np.random.default_rng(0)
    sensor = SensorModel(100, GAIN_E, READ_NOISE_E)
    workers = radiometry.worker_count()
    with tempfile.TemporaryDirectory(prefix="gonio-bench-raw-") as tmp:
        progress("writing the DNGs")
        paths = []
        first = None
        for k, rel in enumerate(BRACKET):
            dn = synthetic_frame(height, width, rel, rng)
            if first is None:
                first = dn
            paths.append(
                write_dng(
                    Path(tmp) / f"frame-{k}.dng",
                    dn,
                    cfa="RGGB",
                    black_level=BLACK,
                    white_level=WHITE,
                    camera_model="gonio bench",
                    exposure_s=0.1 * rel,
                    iso=100,
                )
            )
        assert first is not None
        file_mb = paths[0].stat().st_size / 1e6

        progress("checking decode")
        image = radiometry.decode(paths[0])
        max_error = float(np.max(np.abs(image.rgb - _expected_superpixels(first))))
        if not max_error < 1e-12:
            raise AssertionError(f"decode disagrees with the definition by {max_error:g}")
        del first, image

        progress("timing a bare read and decode")
        bare = decode_t = decode_1 = math.inf
        for _ in range(repeat):  # interleaved, so all three see the same load
            bare = min(bare, _best(lambda: _bare_read(paths[0]), 1))
            decode_t = min(decode_t, _best(lambda: radiometry.decode(paths[0]), 1))
            decode_1 = min(decode_1, _best(lambda: radiometry.decode(paths[0], workers=1), 1))

        progress("timing the 3-frame bracket")

        def decode_bracket() -> list[radiometry.Exposure]:
            return [
                radiometry.Exposure(radiometry.decode(p, check=False), 0.1 * rel, 100)
                for p, rel in zip(paths, BRACKET, strict=True)
            ]

        decoded = decode_bracket()
        merge_t = _best(lambda: radiometry.merge_bracket(decoded, sensor), repeat)
        decoded.clear()  # free the frames before timing the whole bracket
        bracket_t = bare3 = math.inf
        for _ in range(repeat):
            bare3 = min(bare3, _best(lambda: [_bare_read(p) for p in paths], 1))
            bracket_t = min(
                bracket_t,
                _best(lambda: radiometry.merge_bracket(decode_bracket(), sensor), 1),
            )

    mp = width * height / 1e6
    rows = [
        RawRow("bare read: rawpy.imread + raw copy", bare, note=f"{mp / bare:.0f} MP/s"),
        RawRow(
            f"decode, {workers} threads",
            decode_t,
            "bare read",
            bare,
            DECODE_TARGET,
            f"{mp / decode_t:.0f} MP/s",
        ),
        RawRow("decode, 1 thread", decode_1, "bare read", bare, DECODE_TARGET),
        RawRow("3 decodes + HDR merge", bracket_t, "3 bare reads", bare3),
        RawRow("HDR merge of 3 decoded frames", merge_t),
    ]
    figures = render_throughput()
    render = figures.mp_per_s if figures is not None else None
    rows.append(
        RawRow(
            "simulated camera render (one ROI)",
            figures.render_s if figures is not None else None,
            "BRDF eval of its pairs" if figures is not None else "",
            figures.eval_s if figures is not None else None,
            note="not measured: run from the project folder (configs/ holds the scene)"
            if figures is None
            else f"{figures.mp_per_s:.1f} MP/s of ROI ({figures.roi_mp:.2f} MP)",
        )
    )
    return RawBench(
        width=width,
        height=height,
        bits=BITS,
        cfa="RGGB",
        repeat=repeat,
        workers=workers,
        file_mb=file_mb,
        max_decode_error=max_error,
        rows=rows,
        render_mp_per_s=render,
    )
