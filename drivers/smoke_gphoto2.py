"""Smoke test of the tethered camera: ``python -m drivers.smoke_gphoto2 --rig RIG``.

Run it once with the real body attached before a first measurement.  It
connects as ``gonio acquire`` would (:class:`drivers.gphoto2.Gphoto2Camera`
from the rig file's ``[camera]`` table), prints the model, port, the body's
serial, its shutter counter and shutter kind, and the exposure and ISO it would
set; then, after the user confirms (one frame costs one shutter actuation), it
takes ONE frame, counts it in the shutter ledger before the release (as every
capture is counted), downloads it, decodes it with
:func:`gonio.radiometry.decode` and prints the mean level of each channel
(0 = black, 1 = full scale).

Decisions
---------
* Nothing is released without a "y" on standard input, or ``--yes``.
* The actuation is recorded in the ledger (``--ledger``, else the usual
  ``GONIO_LEDGER`` / user data default) under the run id ``smoke-<time>``; the
  body is registered with the rig file's ``rated_life`` when first seen.
* The frame goes to ``--out`` (default: a new folder under the system's
  temporary directory) and is kept, so it can be opened in a RAW viewer.
* Exit status: 0 when the frame was decoded, 1 when the user declined, 2 on a
  gonio error (one line on stderr, as the CLI does).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from drivers.gphoto2 import Gphoto2Camera
from gonio.capture import ShutterLedger, ledger_path
from gonio.config import Gphoto2CameraConfig, load_rig
from gonio.errors import ConfigError, GonioError
from gonio.radiometry import decode

__all__ = ["main", "smoke"]


def smoke(
    rig_path: Path,
    *,
    exposure_s: float,
    iso: int,
    out: Path,
    ledger: Path | None,
    confirm: Callable[[str], bool],
    say: Callable[[str], None] = print,
    gp: object = None,
) -> int:
    """Connect, describe, and (if confirmed) take and decode one frame; the exit status."""
    rig = load_rig(rig_path)
    if not isinstance(rig.camera, Gphoto2CameraConfig):
        raise ConfigError(
            f"{rig_path}: camera.kind: the smoke test drives a tethered camera; expected "
            f"'gphoto2' (got {rig.camera.kind!r})"
        )
    with Gphoto2Camera.from_rig(rig, gp) as camera:
        count = camera.shutter_count
        say(f"camera: {camera.model} on {camera.port}")
        say(f"serial: {camera.body_serial or '(not reported)'} (rig file: {camera.serial})")
        say(f"shutter counter: {'not reported' if count is None else count}")
        say(f"shutter: {camera.shutter}")
        if camera.aperture is not None:
            say(f"aperture: f/{camera.aperture:g}")
        used_s, used_iso = camera.nearest_settings(exposure_s, iso)
        say(f"exposure: {used_s:g} s at ISO {used_iso} (asked {exposure_s:g} s, ISO {iso})")
        with ShutterLedger(ledger_path(ledger)) as book:
            body = book.ensure_body(camera.serial, rig.camera.rated_life, rig.camera.shutter)
            say(f"ledger: {book.path}: {body.actuations} actuations of {camera.serial}")
            note = camera.counter_note(body.actuations)
            if note is not None:
                say(f"note: {note}")
            if not confirm("Take ONE frame? It costs one shutter actuation. [y/N] "):
                say("nothing taken")
                return 1
            out.mkdir(parents=True, exist_ok=True)
            run_id = f"smoke-{time.strftime('%Y%m%dT%H%M%S')}"
            trigger = book.trigger(camera.serial, run_id, 0, 0, camera.shutter)
            info = camera.capture(exposure_s, iso, out / "smoke.dng", trigger)
            if trigger.actuation_id is not None:
                book.mark_arrived(trigger.actuation_id, info.path)
        say(f"frame: {info.path} ({info.path.stat().st_size:,} bytes)")
        image = decode(info.path, check=False)
        values = image.mono[..., None] if image.rgb is None else image.rgb
        names = ("mono",) if image.rgb is None else ("r", "g", "b")
        means = np.mean(values.reshape(-1, values.shape[-1]), axis=0)
        levels = ", ".join(f"{n} {m:.4f}" for n, m in zip(names, means, strict=True))
        say(f"mean level (0 black, 1 full scale): {levels}")
        if image.all_dark:
            say("the frame is all dark: is the lens cap off and the light on?")
        if image.all_saturated:
            say("the frame is saturated: shorten --exposure")
    return 0


def _ask(prompt: str) -> bool:
    try:
        return input(prompt).strip().lower() in ("y", "yes")
    except EOFError:
        return False


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m drivers.smoke_gphoto2",
        description="Connect to the rig's tethered camera and take ONE frame (after asking).",
    )
    parser.add_argument(
        "--rig", type=Path, required=True, help="rig file with [camera] kind = 'gphoto2'"
    )
    parser.add_argument(
        "--exposure", type=float, default=0.01, help="exposure time, s (default 0.01)"
    )
    parser.add_argument("--iso", type=int, default=100, help="ISO (default 100)")
    parser.add_argument(
        "--out", type=Path, default=None, help="folder for the frame (default: a temporary one)"
    )
    parser.add_argument(
        "--ledger",
        type=Path,
        default=None,
        help="shutter ledger (default: GONIO_LEDGER or the user's)",
    )
    parser.add_argument("--yes", action="store_true", help="take the frame without asking")
    args = parser.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="gonio-smoke-"))
    try:
        return smoke(
            args.rig,
            exposure_s=args.exposure,
            iso=args.iso,
            out=out,
            ledger=args.ledger,
            confirm=(lambda _p: True) if args.yes else _ask,
        )
    except GonioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
