"""The rig's camera: a tethered body driven through libgphoto2 (the ``gphoto2`` bindings).

:class:`Gphoto2Camera` implements :class:`gonio.devices.Camera` over
python-gphoto2 (PyPI ``gphoto2``, whose wheels bundle libgphoto2), installed by
the optional extra ``gonio[camera]``.  A rig file selects it with
``[camera] kind = "gphoto2"``; the keys it reads are ``serial``, ``shutter``,
``model``, ``aperture``, ``delete_from_card`` and ``allow_unreported_serial``
(:class:`gonio.config.Gphoto2CameraConfig`).

Decisions
---------
* **The bindings are injected.**  ``Gphoto2Camera(config, gp=None)`` imports
  ``gphoto2`` only when constructed with ``gp=None``, so ``gonio`` and its tests
  run without it; a missing package is one :class:`ConfigError` line naming
  ``pip install 'gonio[camera]'``.  Tests pass a fake of the bindings
  (``tests/support/fake_gphoto2.py``) whose names are checked against the real
  module.  Only ``Camera``, ``CameraList`` (through ``Camera.autodetect()``),
  ``PortInfoList``, ``CameraAbilitiesList``, widgets, ``CameraFile`` and
  ``GPhoto2Error`` are used; a list is read with ``count`` / ``get_name`` /
  ``get_value`` (iterating a ``CameraList`` is deprecated in 2.6).
* **Finding the body.**  ``Camera.autodetect()`` lists the attached cameras as
  (model, port).  With ``[camera] model`` only that model is considered (equal
  ignoring case; failing that, the models containing it).  Each candidate is
  opened on its own port (its port info and abilities looked up as gphoto2 does)
  and its serial read from the config tree: :data:`SERIAL_WIDGETS`
  (``eosserialnumber``, Canon's body serial, then ``serialnumber``).  A body
  matches when any of them equals the rig file's ``serial`` ignoring case,
  blanks and leading zeros.  Other candidates are closed again.  A body whose
  serial differs is refused (:class:`ConfigError` naming what was found and
  what the rig file says: the shutter ledger is keyed on the serial); a body
  that reports none is refused too unless ``allow_unreported_serial = true``
  and it is the only candidate.  :attr:`serial` is always the rig file's.
* **Settings are the body's own choices.**  Exposure time, ISO and aperture are
  radio widgets (:data:`EXPOSURE_WIDGETS`, :data:`ISO_WIDGETS`,
  :data:`APERTURE_WIDGETS`: the first present with a numeric choice).  Their
  choices are parsed (:func:`parse_seconds`: ``"1/250"``, ``"0.5"``, ``"30"``,
  ``'1"'``, ``'1"3'``; :func:`parse_iso`; :func:`parse_f_number`); anything
  else (``bulb``, ``Auto``, ``x 1/200``) is skipped, so bulb is never driven and
  a longer exposure gets the longest timed one.  The nearest choice in log
  space is set (a tie goes to the smaller value) and reported:
  :attr:`CaptureInfo.exposure_s` and ``.iso`` are the values set, never the
  values asked for.  :meth:`nearest_settings` answers the same without
  touching the body (a resumed run reuses a frame with the values it had).
  The aperture is set once at connection when the rig file gives one.  Before
  every frame the exposure and ISO widgets are read with
  ``get_single_config`` and written with ``set_single_config`` when they
  differ (libgphoto2 falls back to the whole tree for drivers without
  single-widget access): two short USB exchanges that also prove the body is
  still there, so a camera that went away (or whose dial was turned) fails
  *before* the next trigger, costing nothing.
* **RAW only.**  The first of :data:`FORMAT_WIDGETS` the body has is set to a
  RAW-only choice (containing "RAW", no "+", not Canon's reduced ``sRAW`` /
  ``mRAW``; plain ``RAW`` preferred); when the body has such a widget but no
  such choice, or does not keep it, connecting fails with a
  :class:`CaptureError`.  A file that arrives as a JPEG anyway is a
  CaptureError after the trigger (it counts).
* **Capture.**  Settings first, then ``on_trigger()`` (the ledger's row is on
  disk), then ``camera.capture(GP_CAPTURE_IMAGE)``, then ``file_get(folder,
  name, GP_FILE_TYPE_NORMAL)`` saved to a temporary name beside the target and
  renamed (a file at the target is whole), then ``file_delete`` when
  ``delete_from_card``.  The file keeps the camera's extension: a path asked as
  ``pose-00001-0.dng`` for a body that writes CR2 becomes ``pose-00001-0.cr2``,
  and that path is returned in :class:`CaptureInfo` (the run loop records and
  decodes ``info.path``).  A failure before ``on_trigger`` spends nothing; one
  after it raises CaptureError but the actuation stays counted.  A delete that
  fails is a warning (the frame did arrive), counted in :attr:`delete_failures`.
* **Errors** from libgphoto2 (``GPhoto2Error`` with ``.code``) become one line
  naming the camera (model and serial) and what to do (:func:`advice`): busy or
  claimed (close gvfs-gphoto2-volume-monitor, a file manager, another gphoto2;
  or the lens could not focus), disconnected (check the USB cable and power),
  card full (free the card or enable ``delete_from_card``), timeout.  While
  connecting they are :class:`CommError`; during a capture
  :class:`CaptureError`, which the run loop retries (``[camera] retries``).
  After "card full" later captures are refused before the trigger, so a run
  does not count phantom actuations pose after pose.
* **The shutter counter** is read from the first of :data:`COUNTER_WIDGETS`
  (``shuttercounter``: Canon EOS and others; ``shuttercount``) the body has,
  fresh at each read (:attr:`shutter_count`, None where the body has none or
  the value is not a number).  It is never adopted: :meth:`counter_note` words
  a disagreement with the ledger's count for the run's notes, and
  ``gonio shutter set-count`` is how a user adopts a reading.
* **Mechanical or electronic** is what the body reports in the first of
  :data:`SHUTTER_KIND_WIDGETS` it has, when its value says (``electronic`` /
  ``silent`` / ``on`` against ``mechanical`` / ``off``); otherwise the rig
  file's ``shutter``.  These widget names differ between makers and are a
  starting list, not a survey.
* :meth:`close` calls ``camera.exit()`` (idempotent).
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import math
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from gonio.config import Gphoto2CameraConfig, RigConfig
from gonio.devices import CaptureInfo, ShutterKind
from gonio.errors import CaptureError, CommError, ConfigError

__all__ = [
    "APERTURE_WIDGETS",
    "COUNTER_WIDGETS",
    "EXPOSURE_WIDGETS",
    "FORMAT_WIDGETS",
    "ISO_WIDGETS",
    "SERIAL_WIDGETS",
    "SHUTTER_KIND_WIDGETS",
    "Gphoto2Camera",
    "advice",
    "import_gphoto2",
    "nearest_choice",
    "parse_f_number",
    "parse_iso",
    "parse_seconds",
    "raw_choice",
]

log = logging.getLogger(__name__)

#: Widgets holding the body's serial number, in the order they are read.
SERIAL_WIDGETS = ("eosserialnumber", "serialnumber")
#: Widgets holding the body's own shutter counter.
COUNTER_WIDGETS = ("shuttercounter", "shuttercount")
#: Exposure-time widgets (Nikon has both; the first with numeric choices is used).
EXPOSURE_WIDGETS = ("shutterspeed", "shutterspeed2")
ISO_WIDGETS = ("iso",)
APERTURE_WIDGETS = ("aperture", "f-number")
#: Image format widgets: Canon's ``imageformat``, Nikon's and Sony's ``imagequality``.
FORMAT_WIDGETS = ("imageformat", "imagequality")
#: Widgets that may say which shutter fires.
SHUTTER_KIND_WIDGETS = ("shuttertype", "shuttermode", "silentmode")
#: Extensions of files that are not RAW.
_NOT_RAW = {".jpg", ".jpeg", ".heif", ".heic", ".hif", ".tif", ".tiff", ".mov", ".mp4"}

_NUMBER = r"(\d+(?:\.\d*)?|\.\d+)"
_SECONDS_RE = re.compile(rf"^{_NUMBER}\s*(?:/\s*{_NUMBER})?\s*(?:s|sec|\"|'')?$", re.IGNORECASE)
_SONY_SECONDS_RE = re.compile(r'^(\d+)"(\d+)$')  # 1"3 is 1.3 s
_ISO_RE = re.compile(r"^(?:ISO\s*)?(\d+)$", re.IGNORECASE)
_F_RE = re.compile(rf"^(?:f\s*/?\s*)?{_NUMBER}$", re.IGNORECASE)
_REDUCED_RAW_RE = re.compile(r"\b[SM]\s*-?RAW", re.IGNORECASE)


# --------------------------------------------------------------------------- parsing


def parse_seconds(text: str) -> float | None:
    """An exposure-time choice in seconds (``"1/250"``, ``"0.5"``, ``'30"'``), or None."""
    t = str(text).strip()
    sony = _SONY_SECONDS_RE.match(t)
    if sony:
        return float(f"{sony.group(1)}.{sony.group(2)}")
    m = _SECONDS_RE.match(t)
    if not m:
        return None
    value = float(m.group(1))
    if m.group(2) is not None:
        denominator = float(m.group(2))
        if denominator <= 0:
            return None
        value /= denominator
    return value if math.isfinite(value) and value > 0 else None


def parse_iso(text: str) -> int | None:
    """An ISO choice (``"100"``, ``"ISO 100"``), or None (``"Auto"``, ``"H1"``)."""
    m = _ISO_RE.match(str(text).strip())
    return int(m.group(1)) if m and int(m.group(1)) > 0 else None


def parse_f_number(text: str) -> float | None:
    """An aperture choice as an f-number (``"5.6"``, ``"f/5.6"``, ``"F5.6"``), or None."""
    m = _F_RE.match(str(text).strip())
    if not m:
        return None
    value = float(m.group(1))
    return value if value > 0 else None


def nearest_choice(
    choices: Sequence[str], target: float, parse: Callable[[str], float | None]
) -> tuple[str, float] | None:
    """The choice nearest ``target`` in log space (a tie to the smaller), with its value.

    Choices ``parse`` cannot read are skipped; None when none can be read.
    """
    if not (math.isfinite(target) and target > 0):
        raise ValueError(f"target must be a finite number > 0, got {target}")
    best: tuple[float, float, str] | None = None
    goal = math.log(target)
    for choice in choices:
        value = parse(choice)
        if value is None:
            continue
        key = (abs(math.log(value) - goal), float(value), choice)
        if best is None or key[:2] < best[:2]:
            best = key
    return None if best is None else (best[2], best[1])


def raw_choice(choices: Sequence[str]) -> str | None:
    """The RAW-only image format among ``choices`` (plain ``RAW`` first), or None."""
    candidates = [
        c for c in choices if "RAW" in c.upper() and "+" not in c and not _REDUCED_RAW_RE.search(c)
    ]
    for choice in candidates:
        if choice.strip().upper() == "RAW":
            return choice
    return candidates[0] if candidates else None


def _serial_key(serial: str) -> str:
    key = "".join(str(serial).split()).casefold().lstrip("0")
    return key or "0"


def _shutter_kind(value: object) -> ShutterKind | None:
    text = str(value).strip().casefold()
    if "electronic" in text or "silent" in text or text in ("on", "1", "true"):
        return "electronic"
    if "mechanical" in text or text in ("off", "0", "false"):
        return "mechanical"
    return None


# --------------------------------------------------------------------------- errors


def import_gphoto2(source: str | os.PathLike[str] | None = None) -> Any:
    """The ``gphoto2`` module, or one ConfigError line saying how to install it."""
    try:
        return importlib.import_module("gphoto2")
    except ImportError as exc:
        where = f"{source}: " if source is not None else ""
        missing = isinstance(exc, ModuleNotFoundError) and exc.name == "gphoto2"
        why = "which is not installed" if missing else f"which cannot be imported ({exc})"
        raise ConfigError(
            f"{where}camera.kind: 'gphoto2' needs the gphoto2 package (python-gphoto2, with "
            f"libgphoto2), {why}: pip install 'gonio[camera]'"
        ) from None


def advice(gp: Any, code: int) -> str:
    """What a user should do about a libgphoto2 error ``code``."""

    def codes(*names: str) -> set[int]:
        return {int(getattr(gp, n)) for n in names if hasattr(gp, n)}

    if code in codes("GP_ERROR_CAMERA_BUSY", "GP_ERROR_IO_USB_CLAIM", "GP_ERROR_IO_LOCK"):
        return (
            "the camera is busy or held by another program: close whatever else uses it "
            "(gvfs-gphoto2-volume-monitor, a file manager that mounted it, another gphoto2, "
            "a tethering program) and try again; a body that cannot focus also reports busy, "
            "so set the lens to manual focus"
        )
    if code in codes(
        "GP_ERROR_MODEL_NOT_FOUND",
        "GP_ERROR_IO",
        "GP_ERROR_IO_USB_FIND",
        "GP_ERROR_IO_READ",
        "GP_ERROR_IO_WRITE",
        "GP_ERROR_IO_INIT",
        "GP_ERROR_IO_USB_CLEAR_HALT",
        "GP_ERROR_OS_FAILURE",
        "GP_ERROR_UNKNOWN_PORT",
    ):
        return (
            "the camera is not answering on USB: check the USB cable and the camera's power "
            "(switched on, battery charged, auto power-off disabled), then reconnect"
        )
    if code in codes("GP_ERROR_NO_SPACE"):
        return (
            "the camera's card is full: free space on the card, or set "
            "[camera] delete_from_card = true"
        )
    if code in codes("GP_ERROR_TIMEOUT"):
        return (
            "the camera did not answer in time: check the USB cable and that the camera is "
            "awake and not in bulb, then try again"
        )
    if code in codes("GP_ERROR_CAMERA_ERROR"):
        return "the camera reported an error: check its display (lens, card, battery)"
    if code in codes("GP_ERROR_NOT_SUPPORTED"):
        return "the camera does not allow this over USB in its present mode: set the mode dial to M"
    return "check the camera and its USB connection"


def _reason(exc: BaseException) -> str:
    text = getattr(exc, "string", None) or str(exc)
    code = getattr(exc, "code", None)
    text = " ".join(str(text).split())
    return f"{text} (gphoto2 error {code})" if code is not None else text


# --------------------------------------------------------------------------- the camera


class Gphoto2Camera:
    """A :class:`gonio.devices.Camera` on a body tethered through libgphoto2.

    Parameters
    ----------
    config:
        The rig file's ``[camera]`` table (``kind = "gphoto2"``).
    gp:
        The ``gphoto2`` module, or a stand-in with its names; None imports it.
    source:
        The rig file, for messages.

    Attributes
    ----------
    serial:
        The rig file's serial (the shutter ledger's key), checked against the body's.
    body_serial:
        The serial the body reports (None when it reports none).
    model, port:
        The body's model and port as ``gphoto2 --auto-detect`` lists them.
    shutter:
        ``"mechanical"`` or ``"electronic"``: as the body reports it, else the rig file's.
    aperture:
        The f-number set at connection (None when the rig file gives none).
    frames:
        Captures released by this driver.
    delete_failures:
        Frames downloaded but not deleted from the card.

    Raises
    ------
    ConfigError
        The gphoto2 package is missing, or the body's serial is not the rig file's.
    CommError
        No camera, no camera of the model, or libgphoto2 failed while connecting.
    CaptureError
        The body cannot be set to RAW, or offers no exposure time or ISO to set.
    """

    def __init__(
        self,
        config: Gphoto2CameraConfig,
        gp: Any = None,
        *,
        source: str | os.PathLike[str] | None = None,
    ) -> None:
        self.config = config
        self.source = source
        self._gp = import_gphoto2(source) if gp is None else gp
        self.serial = config.serial
        self.body_serial: str | None = None
        self.model = config.model or "camera"
        self.port = ""
        self.shutter: ShutterKind = config.shutter
        self.aperture: float | None = None
        self.frames = 0
        self.delete_failures = 0
        self._camera: Any = None
        self._closed = False
        self._card_full = False
        self._choices: dict[str, list[str]] = {}
        self._exposure_widget = ""
        self._iso_widget = ""
        self._counter_widget: str | None = None
        camera, tree = self._find()
        self._camera = camera
        try:
            self._configure(tree)
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_rig(cls, rig: RigConfig, gp: Any = None) -> Gphoto2Camera:
        """The camera of ``rig`` (its ``[camera]`` table must be ``kind = "gphoto2"``)."""
        camera = rig.camera
        if not isinstance(camera, Gphoto2CameraConfig):
            raise ConfigError(
                f"{rig.source}: camera.kind: expected 'gphoto2' (got {camera.kind!r})"
            )
        return cls(camera, gp, source=rig.source)

    # ------------------------------------------------------------------ the Camera protocol
    def capture(
        self, exposure_s: float, iso: int, path: Path, on_trigger: Callable[[], None]
    ) -> CaptureInfo:
        """Expose one RAW frame and download it (see the module docstring).

        Parameters
        ----------
        exposure_s:
            Exposure time asked for, seconds; the nearest the body offers is used.
        iso:
            ISO asked for; the nearest the body offers is used.
        path:
            Where to write the file; its extension becomes the camera's.
        on_trigger:
            Called once, just before the shutter is released.

        Returns
        -------
        CaptureInfo
            The file written, and the exposure time and ISO actually set.

        Raises
        ------
        CaptureError
            A bad argument or a failed setting (before the trigger: nothing spent),
            or a failed release or download (after it: the actuation counts).
        """
        gp = self._gp
        if not (math.isfinite(exposure_s) and 0.0 < exposure_s <= 3600.0):
            raise CaptureError(
                f"camera {self.label}: exposure {exposure_s} s; expected a time in (0, 3600] s"
            )
        if not 1 <= int(iso) <= 1_000_000:
            raise CaptureError(f"camera {self.label}: ISO {iso}; expected 1..1000000")
        if self._closed:
            raise CaptureError(f"camera {self.label}: the camera is closed")
        if self._card_full:
            raise CaptureError(
                f"camera {self.label}: the card was full at the last capture; "
                + advice(gp, int(gp.GP_ERROR_NO_SPACE))
                + " (nothing was released)"
            )
        exposure_text, exposure_used, iso_text, iso_used = self._nearest(exposure_s, iso)
        try:
            self._write(self._exposure_widget, exposure_text)
            self._write(self._iso_widget, iso_text)
        except gp.GPhoto2Error as exc:
            raise CaptureError(self._failure("setting the exposure", exc)) from None
        on_trigger()
        try:
            where = self._camera.capture(gp.GP_CAPTURE_IMAGE)
        except gp.GPhoto2Error as exc:
            if int(exc.code) == int(gp.GP_ERROR_NO_SPACE):
                self._card_full = True
            raise CaptureError(
                self._failure(
                    "releasing the shutter", exc, "(the actuation is counted in the ledger)"
                )
            ) from None
        self.frames += 1
        folder, name = str(where.folder), str(where.name)
        suffix = Path(name).suffix.lower()
        target = Path(path).with_suffix(suffix) if suffix else Path(path)
        if suffix in _NOT_RAW:
            self._delete(folder, name)
            raise CaptureError(
                f"camera {self.label}: the camera delivered {name}, not a RAW file; set its "
                "image quality to RAW only (not RAW + JPEG) and check the mode dial is on M"
            )
        self._download(folder, name, target)
        self._delete(folder, name)
        return CaptureInfo(target, exposure_used, iso_used, self.shutter, True)

    # ------------------------------------------------------------------ extras
    @property
    def label(self) -> str:
        """The body as messages name it: model and serial."""
        return f"{self.model} (serial {self.serial})"

    def nearest_settings(self, exposure_s: float, iso: int) -> tuple[float, int]:
        """The exposure time (s) and ISO a capture asking for these would use."""
        _, exposure_used, _, iso_used = self._nearest(exposure_s, iso)
        return exposure_used, iso_used

    @property
    def shutter_count(self) -> int | None:
        """The body's own shutter counter now, or None where it reports none (never adopted)."""
        if self._counter_widget is None or self._closed:
            return None
        try:
            value = self._camera.get_single_config(self._counter_widget).get_value()
        except self._gp.GPhoto2Error as exc:
            log.warning("camera %s: cannot read %s: %s", self.label, self._counter_widget, exc)
            return None
        try:
            return int(str(value).strip())
        except ValueError:
            return None

    def counter_note(self, ledger_count: int) -> str | None:
        """One line for the run's notes when the body's counter disagrees with the ledger's.

        Parameters
        ----------
        ledger_count:
            The ledger's count of this body (:attr:`gonio.capture.Body.actuations`).

        Returns
        -------
        str or None
            None when the body reports no counter or it agrees.
        """
        reading = self.shutter_count
        if reading is None or reading == int(ledger_count):
            return None
        return (
            f"camera {self.label}: the body's shutter counter reads {reading}, the ledger "
            f"counts {int(ledger_count)} ({reading - int(ledger_count):+d}); the ledger stays "
            "the authority (bodies differ in what they count); adopt a reading you trust with "
            f"'gonio shutter set-count {self.serial} N'"
        )

    def close(self) -> None:
        """Release the camera (``camera.exit()``; idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._camera is not None:
            with contextlib.suppress(self._gp.GPhoto2Error):
                self._camera.exit()

    def __enter__(self) -> Gphoto2Camera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ finding the body
    def _where(self) -> str:
        return f"{self.source}: " if self.source is not None else ""

    def _find(self) -> tuple[Any, Any]:
        """Open the attached body the rig file names; (camera, its config tree)."""
        gp = self._gp
        try:
            listed = gp.Camera.autodetect()
            detected = [
                (str(listed.get_name(i)), str(listed.get_value(i))) for i in range(listed.count())
            ]
        except gp.GPhoto2Error as exc:
            raise CommError(
                f"cannot list the attached cameras: {_reason(exc)}; {advice(gp, int(exc.code))}"
            ) from None
        if not detected:
            raise CommError(
                f"no camera is attached (gphoto2 detects none) for serial {self.serial}: check "
                "the USB cable, that the camera is on and in its PTP (not mass-storage) mode, "
                "and that no other program holds it (gvfs-gphoto2-volume-monitor)"
            )
        candidates = self._of_model(detected)
        found: list[str] = []
        failures: list[str] = []
        for model, port in candidates:
            try:
                camera, tree = self._open(model, port)
            except gp.GPhoto2Error as exc:
                failures.append(f"{model} on {port}: {_reason(exc)}; {advice(gp, int(exc.code))}")
                continue
            serials = _read_serials(gp, tree)
            wanted = _serial_key(self.serial)
            if any(_serial_key(s) == wanted for s in serials):
                self.model, self.port, self.body_serial = model, port, serials[0]
                return camera, tree
            if not serials and self.config.allow_unreported_serial and len(candidates) == 1:
                log.warning(
                    "camera %s on %s reports no serial number; trusting the rig file's %r",
                    model,
                    port,
                    self.serial,
                )
                self.model, self.port = model, port
                return camera, tree
            _exit(gp, camera)
            found.append(
                f"{model} on {port} reports serial {serials[0]!r}"
                if serials
                else f"{model} on {port} reports no serial number"
            )
        if failures and not found:
            raise CommError(f"cannot open the camera: {'; '.join(failures)}")
        extra = f" (and could not open: {'; '.join(failures)})" if failures else ""
        hint = (
            "; set [camera] allow_unreported_serial = true to trust the rig file's serial"
            if found and all("no serial" in f for f in found) and len(candidates) == 1
            else ""
        )
        raise ConfigError(
            f"{self._where()}camera.serial: the rig file says {self.serial!r}, but "
            f"{', '.join(found)}{extra}; the shutter ledger is keyed on the serial: attach "
            "the body the rig file names, or correct [camera] serial (and register the new "
            f"body with 'gonio shutter register'){hint}"
        )

    def _of_model(self, detected: list[tuple[str, str]]) -> list[tuple[str, str]]:
        want = self.config.model
        if want is None:
            return detected
        key = want.casefold()
        exact = [d for d in detected if d[0].casefold() == key]
        partial = [d for d in detected if key in d[0].casefold()]
        if exact or partial:
            return exact or partial
        listed = ", ".join(f"{m} on {p}" for m, p in detected)
        raise CommError(
            f"{self._where()}camera.model: no {want!r} is attached (gphoto2 detects: {listed}); "
            "set [camera] model to one of those, or leave it out"
        )

    def _open(self, model: str, port: str) -> tuple[Any, Any]:
        """``gp.Camera`` on ``port`` with ``model``'s driver, initialised; and its config tree."""
        gp = self._gp
        camera = gp.Camera()
        ports = gp.PortInfoList()
        ports.load()
        camera.set_port_info(ports[ports.lookup_path(port)])
        abilities = gp.CameraAbilitiesList()
        abilities.load()
        camera.set_abilities(abilities[abilities.lookup_model(model)])
        camera.init()
        try:
            return camera, camera.get_config()
        except BaseException:
            _exit(gp, camera)
            raise

    # ------------------------------------------------------------------ configuring it
    def _configure(self, tree: Any) -> None:
        gp = self._gp
        try:
            self._set_raw(tree)
            self._exposure_widget = self._numeric_widget(
                tree, EXPOSURE_WIDGETS, parse_seconds, "an exposure time"
            )
            self._iso_widget = self._numeric_widget(tree, ISO_WIDGETS, parse_iso, "an ISO")
            if self.config.aperture is not None:
                self._set_aperture(tree, self.config.aperture)
            self._counter_widget = next(
                (n for n in COUNTER_WIDGETS if _child(gp, tree, n) is not None), None
            )
            self._read_shutter_kind(tree)
        except gp.GPhoto2Error as exc:
            raise CommError(self._failure("configuring the camera", exc)) from None
        count = self.shutter_count
        log.info(
            "camera %s on %s: body serial %s, shutter %s, counter %s",
            self.label,
            self.port,
            self.body_serial,
            self.shutter,
            "not reported" if count is None else count,
        )

    def _set_raw(self, tree: Any) -> None:
        for name in FORMAT_WIDGETS:
            widget = _child(self._gp, tree, name)
            if widget is None:
                continue
            choices = _choices(widget)
            choice = raw_choice(choices)
            if choice is None:
                raise CaptureError(
                    f"camera {self.label}: {name} offers no RAW-only format (it offers "
                    f"{', '.join(map(repr, choices)) or 'nothing'}); gonio needs RAW files: "
                    "check the mode dial is on M (auto and scene modes force JPEG)"
                )
            self._write(name, choice)
            got = str(self._camera.get_single_config(name).get_value())
            if got != choice:
                raise CaptureError(
                    f"camera {self.label}: {name} did not take {choice!r} (it reads {got!r}); "
                    "gonio needs RAW files: check the mode dial is on M"
                )
            return

    def _numeric_widget(
        self,
        tree: Any,
        names: Sequence[str],
        parse: Callable[[str], float | None],
        what: str,
    ) -> str:
        for name in names:
            widget = _child(self._gp, tree, name)
            if widget is None:
                continue
            choices = _choices(widget)
            if not any(parse(c) is not None for c in choices):
                continue
            if widget.get_readonly():
                raise CaptureError(
                    f"camera {self.label}: {name} is read-only: set the camera's mode dial to "
                    "M (manual) so that gonio can set the exposure"
                )
            self._choices[name] = choices
            return name
        raise CaptureError(
            f"camera {self.label}: the body offers no {what} to set (looked for "
            f"{', '.join(names)}): set the mode dial to M (manual)"
        )

    def _set_aperture(self, tree: Any, f_number: float) -> None:
        try:
            name = self._numeric_widget(tree, APERTURE_WIDGETS, parse_f_number, "an aperture")
        except CaptureError:
            raise CaptureError(
                f"camera {self.label}: the rig file sets aperture = {f_number:g} but the body "
                f"offers no aperture to set (looked for {', '.join(APERTURE_WIDGETS)}; a manual "
                "lens?): set it on the lens and remove [camera] aperture"
            ) from None
        chosen = nearest_choice(self._choices[name], f_number, parse_f_number)
        assert chosen is not None  # _numeric_widget found a numeric choice
        self._write(name, chosen[0])
        self.aperture = chosen[1]
        if not math.isclose(chosen[1], f_number, rel_tol=0.02):
            log.info("camera %s: aperture f/%g asked, f/%g set", self.label, f_number, chosen[1])

    def _read_shutter_kind(self, tree: Any) -> None:
        for name in SHUTTER_KIND_WIDGETS:
            widget = _child(self._gp, tree, name)
            if widget is None:
                continue
            kind = _shutter_kind(widget.get_value())
            if kind is None:
                continue
            if kind != self.config.shutter:
                log.warning(
                    "camera %s: %s = %r: the body fires its %s shutter; the rig file says %s",
                    self.label,
                    name,
                    widget.get_value(),
                    kind,
                    self.config.shutter,
                )
            self.shutter = kind
            return

    # ------------------------------------------------------------------ internals
    def _nearest(self, exposure_s: float, iso: int) -> tuple[str, float, str, int]:
        exposure = nearest_choice(self._choices[self._exposure_widget], exposure_s, parse_seconds)
        sensitivity = nearest_choice(self._choices[self._iso_widget], float(iso), parse_iso)
        assert exposure is not None  # both widgets were checked for a numeric choice
        assert sensitivity is not None
        if abs(math.log(exposure[1] / exposure_s)) > math.log(2.0) / 3.0:
            log.warning(
                "camera %s: exposure %g s asked, the nearest the body offers is %s",
                self.label,
                exposure_s,
                exposure[0],
            )
        return exposure[0], exposure[1], sensitivity[0], int(sensitivity[1])

    def _write(self, name: str, value: str) -> None:
        """Set one widget to ``value`` (read first; written only when it differs)."""
        widget = self._camera.get_single_config(name)
        if str(widget.get_value()) != value:
            widget.set_value(value)
            self._camera.set_single_config(name, widget)

    def _download(self, folder: str, name: str, target: Path) -> None:
        gp = self._gp
        partial = target.with_name(f".{target.name}.part")
        try:
            camera_file = self._camera.file_get(folder, name, gp.GP_FILE_TYPE_NORMAL)
            camera_file.save(str(partial))
            os.replace(partial, target)
        except gp.GPhoto2Error as exc:
            with contextlib.suppress(OSError):
                partial.unlink()
            raise CaptureError(
                self._failure(
                    f"downloading {folder.rstrip('/')}/{name}",
                    exc,
                    "(the shutter fired and is counted; the file is still on the card)",
                )
            ) from None
        except OSError as exc:
            with contextlib.suppress(OSError):
                partial.unlink()
            raise CaptureError(
                f"camera {self.label}: cannot write {target}: {exc.strerror or exc} (the shutter "
                "fired and is counted; the file is still on the card)"
            ) from None

    def _delete(self, folder: str, name: str) -> None:
        if not self.config.delete_from_card:
            return
        try:
            self._camera.file_delete(folder, name)
        except self._gp.GPhoto2Error as exc:
            self.delete_failures += 1
            log.warning(
                "camera %s: could not delete %s/%s from the card: %s",
                self.label,
                folder.rstrip("/"),
                name,
                _reason(exc),
            )

    def _failure(self, doing: str, exc: Any, after: str = "") -> str:
        tail = f" {after}" if after else ""
        return (
            f"camera {self.label}: {doing} failed: {_reason(exc)}{tail}; "
            f"{advice(self._gp, int(exc.code))}"
        )


def _child(gp: Any, tree: Any, name: str) -> Any:
    """The widget called ``name`` anywhere in ``tree``, or None."""
    try:
        return tree.get_child_by_name(name)
    except gp.GPhoto2Error:
        return None


def _choices(widget: Any) -> list[str]:
    return [str(widget.get_choice(i)) for i in range(widget.count_choices())]


def _read_serials(gp: Any, tree: Any) -> list[str]:
    serials = []
    for name in SERIAL_WIDGETS:
        widget = _child(gp, tree, name)
        if widget is None:
            continue
        value = str(widget.get_value() or "").strip()
        if value:
            serials.append(value)
    return serials


def _exit(gp: Any, camera: Any) -> None:
    with contextlib.suppress(gp.GPhoto2Error):
        camera.exit()
