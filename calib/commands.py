"""What ``gonio calib geometric|radiometric|kinematic`` do, behind the CLI's thin commands.

Decisions
---------
* **One file, each procedure its part.**  ``--out CALIB.toml`` is updated in
  place when it exists (geometric writes the intrinsics and sample pose,
  kinematic the camera mount, radiometric the light reference, dark, flat,
  hot pixels and colour matrix; the rest is kept), so the lab runs
  ``geometric``, ``kinematic`` (the camera mount goes with the intrinsics)
  then ``radiometric`` into the same file.  ``--calib`` names a different
  starting file.  With neither, a simulated rig starts from
  its scene's true calibration (said so in the output: radiometric needs
  intrinsics for the pixel rays); a real rig's radiometric calibration needs
  a file with measured intrinsics.
* The frames and the references (``dark.npy``, ``flat.npy``,
  ``hot-pixels.npy``) go into ``CALIB.files/`` beside the file; the file
  refers to the references by relative path.
* On the simulated rig the payload also holds the truth and the error
  against it (``truth``), so a run shows what it got right.
* Each procedure draws its figure (:mod:`calib.plots`) into the same folder
  (``radiometric.png``, ``geometric.png``, ``kinematic.png``; ``plot`` in the
  payload) *after* the calibration file is written: a figure matplotlib cannot
  draw from the data (a ValueError or RuntimeError) becomes a note and
  ``plot`` null, with any older figure of that name removed; the calibration
  is kept.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from calib.session import Session
from gonio.calibration import Calibration, load_calibration, save_calibration
from gonio.errors import ConfigError

__all__ = ["run_geometric", "run_kinematic", "run_radiometric"]

R = TypeVar("R")


def _folder(out: Path) -> Path:
    return out.with_name(out.name + ".files")


def _base(
    session: Session,
    out: Path,
    calib: Path | None,
    notes: list[str],
    truth_note: str = "starting from the simulated scene's true calibration (its intrinsics "
    "give the pixel rays; run gonio calib geometric first to measure them)",
) -> Calibration | None:
    """The calibration a procedure starts from: ``--calib``, an existing ``--out``, or the truth."""
    if calib is not None:
        return load_calibration(calib)
    if out.exists():
        notes.append(f"updating {out}")
        return load_calibration(out)
    if session.devices.true_calibration is not None:
        notes.append(truth_note)
        return session.devices.true_calibration
    return None


def _plot(draw: Callable[[R, Path], Any], result: R, path: Path, payload: dict[str, Any]) -> None:
    """Draw ``result``'s figure at ``path``: ``payload["plot"]``, or a note saying why not."""
    import cv2  # the geometric figure reprojects through OpenCV, whose errors are cv2.error

    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        draw(result, path)
    except (ValueError, RuntimeError, OSError, cv2.error) as exc:
        path.unlink(missing_ok=True)  # no stale figure beside the new calibration
        payload["plot"] = None
        payload["notes"].append(
            f"the figure {path.name} could not be drawn ({exc}); the calibration is written"
        )
        return
    payload["plot"] = str(path)


def _finish(
    result: Any,
    payload: dict[str, Any],
    out: Path,
    notes: list[str],
    truth: dict[str, Any] | None,
    draw: Callable[[Any, Path], Any],
    figure: Path,
) -> dict[str, Any]:
    """Write the calibration, then the payload's ``out``, ``notes``, ``truth`` and figure."""
    save_calibration(result.calibration, out)
    payload.update(out=str(out), notes=notes)
    if truth is not None:
        payload["truth"] = truth
    _plot(draw, result, figure, payload)
    return payload


def _session_payload(session: Session, result: Any) -> dict[str, Any]:
    """A procedure's figures with the session's run id and frames."""
    payload: dict[str, Any] = result.as_dict()
    payload["run_id"] = session.run_id
    payload["frames"] = session.frames
    return payload


def _check_out(out: Path) -> None:
    if out.suffix != ".toml":
        raise ConfigError(f"--out {out}: expected a calibration file name ending in .toml")
    if not out.parent.is_dir():
        raise ConfigError(f"--out {out}: the folder {out.parent} does not exist")


def run_radiometric(
    rig: Path,
    scene: Path | None,
    out: Path,
    *,
    calib: Path | None = None,
    ledger: Path | None = None,
    albedo: float = 0.99,
    target_mm: float | None = None,
    exposure_s: float | None = None,
    dark_settings: Sequence[tuple[float, int]] = ((10.0, 100),),
    ask: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Dark, flat, white reference, linearity and colour chart into ``out``; the CLI's payload."""
    from calib import plots, radiometric

    _check_out(out)
    if not 0.0 < albedo <= 1.0:
        raise ConfigError(f"--albedo {albedo}: expected a reflectance in (0, 1]")
    folder = _folder(out)
    notes: list[str] = []
    with Session.open(rig, scene, folder, ledger=ledger, ask=ask) as session:
        base = _base(session, out, calib, notes)
        if base is None:
            raise ConfigError(
                f"{rig}: a real rig's radiometric calibration needs the camera's intrinsics: "
                "run gonio calib geometric --out CALIB.toml first (or pass --calib)"
            )
        if target_mm is not None:
            size_m = target_mm * 1e-3
        elif session.devices.scene is not None:
            size_m = float(session.devices.scene.sample_size_m)
        else:
            raise ConfigError("--target-mm: give the white reference's side in millimetres")
        result = radiometric.calibrate(
            session,
            base,
            folder,
            albedo=albedo,
            size_m=size_m,
            exposure_s=exposure_s,
            dark_settings=dark_settings,
        )
        true = session.devices.true_calibration
        payload = _session_payload(session, result)
    truth = None
    if true is not None:
        truth = {
            "E_ref": list(true.light.e_ref),
            "E_ref_error_pct": [
                100.0 * (m / t - 1.0)
                for m, t in zip(result.white.e_ref, true.light.e_ref, strict=True)
            ],
        }
    figure = folder / "radiometric.png"
    return _finish(result, payload, out, notes, truth, plots.radiometric_png, figure)


def run_geometric(
    rig: Path,
    scene: Path | None,
    out: Path,
    *,
    calib: Path | None = None,
    ledger: Path | None = None,
    board: Any = None,
    ask: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """ChArUco intrinsics and sample pose into ``out``; the CLI's JSON payload."""
    from calib import geometric, plots

    _check_out(out)
    folder = _folder(out)
    notes: list[str] = []
    with Session.open(rig, scene, folder, ledger=ledger, ask=ask) as session:
        base = _base(
            session,
            out,
            calib,
            notes,
            "light, sensor, dark and flat: the simulated scene's true ones "
            "(gonio calib radiometric measures them)",
        )
        result = geometric.calibrate(session, base, board=board)
        notes.extend(result.notes)
        notes.append(
            "camera mount reset to 0 with the new intrinsics: run gonio calib kinematic "
            f"--out {out} to measure the one that goes with them"
        )
        true = session.devices.true_calibration
        payload = _session_payload(session, result)
    truth = None
    if true is not None:
        t = true.intrinsics
        truth = {
            "fx": t.fx,
            "fy": t.fy,
            "cx": t.cx,
            "cy": t.cy,
            "distortion": list(t.distortion),
            "error_pct": {
                k: 100.0 * (getattr(result.intrinsics, k) / getattr(t, k) - 1.0)
                for k in ("fx", "fy", "cx", "cy")
            },
        }
    return _finish(
        result, payload, out, notes, truth, plots.geometric_png, folder / "geometric.png"
    )


def run_kinematic(
    rig: Path,
    scene: Path | None,
    out: Path,
    *,
    calib: Path | None = None,
    ledger: Path | None = None,
    board: Any = None,
    ask: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Joint zero offsets and the camera's mount from board poses; the CLI's JSON payload.

    Needs measured intrinsics (``--calib`` or an existing ``--out``; a
    simulated rig falls back to its true ones, said so).  The camera mount is
    written into ``out`` (it goes with those intrinsics); the offsets are not
    (they belong in the rig file's ``zero_offset_deg``, which the payload
    gives as ``rig_zero_offset_deg``).
    """
    from calib import kinematic, plots

    _check_out(out)
    folder = _folder(out)
    notes: list[str] = []
    with Session.open(rig, scene, folder, ledger=ledger, ask=ask) as session:
        base = _base(session, out, calib, notes)
        if base is None:
            raise ConfigError(
                f"{rig}: the kinematic calibration needs the camera's intrinsics: run gonio calib "
                "geometric --out CALIB.toml first (or pass --calib)"
            )
        result = kinematic.calibrate(session, base, board=board)
        payload = _session_payload(session, result)
        errors = getattr(session.devices.scene, "zero_offset_errors", None)
    notes.append(
        "put rig_zero_offset_deg into the rig file's zero_offset_deg to correct the joints"
    )
    truth = None
    if errors is not None:
        truth = {"offsets_deg": {k: math.degrees(v) for k, v in errors.items()}}
    return _finish(
        result, payload, out, notes, truth, plots.kinematic_png, folder / "kinematic.png"
    )
