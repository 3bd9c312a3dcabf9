"""FakeGphoto2: a fake of the gphoto2 bindings, the boundary of a physical camera.

A camera body cannot exist in CI, so the driver is tested against this fake.

:class:`FakeGphoto2` stands where ``import gphoto2`` (python-gphoto2 2.6) would:
it has the module's names the driver uses (error and widget constants,
``Camera`` with ``autodetect``, ``CameraList``, ``PortInfoList``,
``CameraAbilitiesList``, ``GPhoto2Error``) with the real signatures, and its
cameras return what libgphoto2 returns: a config tree of widgets
(window > sections > radio and text widgets, ``get_child_by_name`` searching
the whole tree and raising ``GP_ERROR_BAD_PARAMETERS`` when absent),
``capture`` returning a ``CameraFilePath`` with ``.folder`` and ``.name``,
``file_get`` returning a ``CameraFile`` with ``save``.  What lies behind it
is a :class:`FakeBody` per attached camera: its model, port, serial, settings,
card and counter, and faults to inject (a ``GPhoto2Error`` code for the next
call of a method, a cable pulled, another program holding the device, a full
card).  ``tests/drivers/test_gphoto2.py`` checks the constants and method
names against the real module whenever it is importable.

Every call a camera receives is appended to :attr:`FakeGphoto2.calls` as
``(method, port, *args)``, so a test can put its own events (``on_trigger``)
in the same list and check their order.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# libgphoto2's result codes and their texts (gp_result_as_string), as in python-gphoto2 2.6.
ERRORS: dict[str, tuple[int, str]] = {
    "GP_ERROR": (-1, "Unspecified error"),
    "GP_ERROR_BAD_PARAMETERS": (-2, "Bad parameters"),
    "GP_ERROR_NOT_SUPPORTED": (-6, "Unsupported operation"),
    "GP_ERROR_IO": (-7, "I/O problem"),
    "GP_ERROR_TIMEOUT": (-10, "Timeout reading from or writing to the port"),
    "GP_ERROR_UNKNOWN_PORT": (-5, "Unknown port"),
    "GP_ERROR_IO_INIT": (-31, "Error initializing the port"),
    "GP_ERROR_IO_READ": (-34, "Error reading from the port"),
    "GP_ERROR_IO_WRITE": (-35, "Error writing to the port"),
    "GP_ERROR_IO_USB_CLEAR_HALT": (-51, "Error clearing a halt condition on the USB port"),
    "GP_ERROR_IO_USB_FIND": (-52, "Could not find the requested device on the USB port"),
    "GP_ERROR_IO_USB_CLAIM": (-53, "Could not claim the USB device"),
    "GP_ERROR_IO_LOCK": (-60, "Could not lock the device"),
    "GP_ERROR_CORRUPTED_DATA": (-102, "Corrupted data"),
    "GP_ERROR_MODEL_NOT_FOUND": (-105, "Unknown model"),
    "GP_ERROR_DIRECTORY_NOT_FOUND": (-107, "Directory not found"),
    "GP_ERROR_FILE_NOT_FOUND": (-108, "File not found"),
    "GP_ERROR_CAMERA_BUSY": (-110, "I/O in progress"),
    "GP_ERROR_CANCEL": (-112, "Operation cancelled"),
    "GP_ERROR_CAMERA_ERROR": (-113, "Camera could not complete operation"),
    "GP_ERROR_OS_FAILURE": (-114, "OS error in camera communication"),
    "GP_ERROR_NO_SPACE": (-115, "Not enough free space"),
}
_TEXTS = {code: text for code, text in ERRORS.values()}

WIDGET_TYPES = {
    "GP_WIDGET_WINDOW": 0,
    "GP_WIDGET_SECTION": 1,
    "GP_WIDGET_TEXT": 2,
    "GP_WIDGET_RANGE": 3,
    "GP_WIDGET_TOGGLE": 4,
    "GP_WIDGET_RADIO": 5,
    "GP_WIDGET_MENU": 6,
    "GP_WIDGET_BUTTON": 7,
    "GP_WIDGET_DATE": 8,
}
OTHER_CONSTANTS = {"GP_OK": 0, "GP_CAPTURE_IMAGE": 0, "GP_FILE_TYPE_NORMAL": 1}

GP_OK = 0
GP_ERROR_BAD_PARAMETERS = ERRORS["GP_ERROR_BAD_PARAMETERS"][0]
GP_ERROR_NOT_SUPPORTED = ERRORS["GP_ERROR_NOT_SUPPORTED"][0]
GP_ERROR_IO = ERRORS["GP_ERROR_IO"][0]
GP_ERROR_UNKNOWN_PORT = ERRORS["GP_ERROR_UNKNOWN_PORT"][0]
GP_ERROR_IO_USB_CLAIM = ERRORS["GP_ERROR_IO_USB_CLAIM"][0]
GP_ERROR_MODEL_NOT_FOUND = ERRORS["GP_ERROR_MODEL_NOT_FOUND"][0]
GP_ERROR_CAMERA_BUSY = ERRORS["GP_ERROR_CAMERA_BUSY"][0]
GP_ERROR_NO_SPACE = ERRORS["GP_ERROR_NO_SPACE"][0]
GP_ERROR_TIMEOUT = ERRORS["GP_ERROR_TIMEOUT"][0]
GP_WIDGET_WINDOW = WIDGET_TYPES["GP_WIDGET_WINDOW"]
GP_WIDGET_SECTION = WIDGET_TYPES["GP_WIDGET_SECTION"]
GP_WIDGET_TEXT = WIDGET_TYPES["GP_WIDGET_TEXT"]
GP_WIDGET_RADIO = WIDGET_TYPES["GP_WIDGET_RADIO"]


class GPhoto2Error(Exception):
    """``gphoto2.GPhoto2Error``: built from a result code, with ``.code`` and ``.string``."""

    def __init__(self, code: int) -> None:
        self.code = int(code)
        self.string = _TEXTS.get(self.code, "Unknown error")
        super().__init__(f"[{self.code}] {self.string}")


# --------------------------------------------------------------------------- widgets


class CameraWidget:
    """``gphoto2.CameraWidget``: a node of a camera's config tree."""

    def __init__(
        self,
        kind: int,
        name: str,
        label: str = "",
        value: Any = None,
        choices: Sequence[str] = (),
        children: Sequence[CameraWidget] = (),
        readonly: bool = False,
    ) -> None:
        self._type = kind
        self._name = name
        self._label = label or name
        self._value = value
        self._choices = list(choices)
        self._children = list(children)
        self._readonly = readonly
        self._changed = False

    def get_name(self) -> str:
        return self._name

    def get_label(self) -> str:
        return self._label

    def get_type(self) -> int:
        return self._type

    def get_readonly(self) -> int:
        return int(self._readonly)

    def get_value(self) -> Any:
        if self._type in (GP_WIDGET_WINDOW, GP_WIDGET_SECTION):
            raise GPhoto2Error(GP_ERROR_BAD_PARAMETERS)
        return self._value

    def set_value(self, value: Any) -> None:
        # like gp_widget_set_value: stored as given; the camera judges it at set_config
        if self._type in (GP_WIDGET_WINDOW, GP_WIDGET_SECTION):
            raise GPhoto2Error(GP_ERROR_BAD_PARAMETERS)
        self._value = value
        self._changed = True

    def changed(self) -> int:
        return int(self._changed)

    def set_changed(self, changed: int) -> None:
        self._changed = bool(changed)

    def count_choices(self) -> int:
        return len(self._choices)

    def get_choice(self, choice_number: int) -> str:
        if not 0 <= choice_number < len(self._choices):
            raise GPhoto2Error(GP_ERROR_BAD_PARAMETERS)
        return self._choices[choice_number]

    def get_choices(self) -> Iterator[str]:
        return iter(list(self._choices))

    def count_children(self) -> int:
        return len(self._children)

    def get_child(self, child_number: int) -> CameraWidget:
        if not 0 <= child_number < len(self._children):
            raise GPhoto2Error(GP_ERROR_BAD_PARAMETERS)
        return self._children[child_number]

    def get_children(self) -> Iterator[CameraWidget]:
        return iter(list(self._children))

    def get_child_by_name(self, name: str) -> CameraWidget:
        """Depth-first, as gp_widget_get_child_by_name; GP_ERROR_BAD_PARAMETERS if absent."""
        found = self._find(name)
        if found is None:
            raise GPhoto2Error(GP_ERROR_BAD_PARAMETERS)
        return found

    def _find(self, name: str) -> CameraWidget | None:
        for child in self._children:
            if child._name == name:
                return child
            deeper = child._find(name)
            if deeper is not None:
                return deeper
        return None


def radio(name: str, value: str, choices: Sequence[str], readonly: bool = False) -> CameraWidget:
    """A ``GP_WIDGET_RADIO`` with its choices."""
    return CameraWidget(GP_WIDGET_RADIO, name, value=value, choices=choices, readonly=readonly)


def text(name: str, value: str, readonly: bool = True) -> CameraWidget:
    """A ``GP_WIDGET_TEXT`` (status values are read-only on a real body)."""
    return CameraWidget(GP_WIDGET_TEXT, name, value=value, readonly=readonly)


def window(sections: dict[str, Sequence[CameraWidget]]) -> CameraWidget:
    """The ``main`` window of a config tree with one section per key."""
    return CameraWidget(
        GP_WIDGET_WINDOW,
        "main",
        "Camera and Driver Configuration",
        children=[
            CameraWidget(GP_WIDGET_SECTION, name, children=list(widgets))
            for name, widgets in sections.items()
        ],
    )


CANON_SPEEDS = (
    "bulb",
    "30",
    "15",
    "8",
    "4",
    "2",
    "1",
    "0.5",
    "1/4",
    "1/8",
    "1/15",
    "1/30",
    "1/60",
    "1/125",
    "1/250",
    "1/500",
    "1/1000",
    "1/2000",
    "1/4000",
    "1/8000",
)
CANON_ISOS = ("Auto", "100", "200", "400", "800", "1600", "3200", "6400")
CANON_APERTURES = ("implicit auto", "2.8", "4", "5.6", "8", "11", "16", "22")
CANON_FORMATS = ("Large Fine JPEG", "Small Normal JPEG", "RAW + Large Fine JPEG", "mRAW", "RAW")


def canon_tree(
    serial: str | None,
    *,
    counter: int | None = 12345,
    speeds: Sequence[str] = CANON_SPEEDS,
    isos: Sequence[str] = CANON_ISOS,
    apertures: Sequence[str] = CANON_APERTURES,
    formats: Sequence[str] | None = CANON_FORMATS,
    extra: Sequence[CameraWidget] = (),
) -> CameraWidget:
    """A Canon EOS-like config tree (names as libgphoto2's ptp2 driver gives them).

    ``serial=None`` makes a body that reports no serial number.
    """
    status = [text("cameramodel", "Canon EOS 5D Mark III"), text("availableshots", "1204")]
    if serial is not None:
        status[:0] = [
            text("serialnumber", "c2f7a1b4e8d94b0e9a6f0d1c2b3a4e5f"),  # the PTP device serial
            text("eosserialnumber", serial),  # the body's serial, as printed on it
        ]
    if counter is not None:
        status.append(text("shuttercounter", str(counter)))
    image = [radio("iso", "100", isos)]
    if formats is not None:
        image.insert(0, radio("imageformat", formats[0], formats))
    capture = [
        radio("autoexposuremode", "Manual", ("P", "TV", "AV", "Manual")),
        radio("shutterspeed", "1/60", speeds),
        radio("aperture", "5.6", apertures),
        *extra,
    ]
    settings = [radio("capturetarget", "Memory card", ("Internal RAM", "Memory card"))]
    return window(
        {"settings": settings, "status": status, "imgsettings": image, "capturesettings": capture}
    )


def nikon_tree(serial: str, *, counter: int | None = None) -> CameraWidget:
    """A Nikon-like tree: ``imagequality``, ``f-number`` and both shutter-speed widgets."""
    status = [text("serialnumber", serial), text("cameramodel", "D850")]
    if counter is not None:
        status.append(text("shuttercounter", str(counter)))
    return window(
        {
            "status": status,
            "imgsettings": [
                radio("imagequality", "JPEG Fine", ("JPEG Basic", "JPEG Fine", "NEF (Raw)")),
                radio("iso", "64", ("64", "100", "200", "400", "800")),
            ],
            "capturesettings": [
                radio("shutterspeed", "x 1/200", ("x 1/200", "Bulb", "Time")),
                radio("shutterspeed2", "1/60", ("1/4000", "1/250", "1/60", "1/15", '1"', '30"')),
                radio("f-number", "f/8", ("f/4", "f/5.6", "f/8", "f/11")),
            ],
        }
    )


# --------------------------------------------------------------------------- the bodies


@dataclass
class FakeBody:
    """One camera on the fake USB bus, and what it holds.

    Attributes
    ----------
    model, port:
        As ``autodetect`` lists it (``"Canon EOS 5D Mark III"``, ``"usb:001,005"``).
    tree:
        Its config tree (the camera's real settings; ``get_config`` hands out copies).
    extension:
        The extension of the files it writes (``".CR2"``).
    payload:
        The bytes of a frame, or ``payload(body)`` returning them.
    counter_widget:
        The widget its actuations count in, when its tree has it.
    card_capacity:
        Files the card can hold (None: unlimited); a capture onto a full card is
        refused with GP_ERROR_NO_SPACE, nothing released.
    faults:
        ``method -> [code, ...]``: the next calls of that method raise those codes.
    plugged, held_elsewhere:
        A pulled cable (every call: GP_ERROR_IO, autodetect no longer lists it);
        another program holding the device (init: GP_ERROR_IO_USB_CLAIM).
    card:
        ``(folder, name) -> bytes`` of the files on its card.
    actuations:
        Shutter releases it performed.
    """

    model: str
    port: str
    tree: CameraWidget
    extension: str = ".CR2"
    payload: bytes | Callable[[FakeBody], bytes] = b"II*\x00fake raw frame"
    counter_widget: str | None = "shuttercounter"
    card_capacity: int | None = None
    faults: dict[str, list[int]] = field(default_factory=dict)
    plugged: bool = True
    held_elsewhere: bool = False
    card: dict[tuple[str, str], bytes] = field(default_factory=dict)
    actuations: int = 0
    folder: str = "/store_00020001/DCIM/100CANON"

    def fail(self, method: str, code: int, times: int = 1) -> None:
        """The next ``times`` calls of ``method`` raise ``GPhoto2Error(code)``."""
        self.faults.setdefault(method, []).extend([int(code)] * times)

    def setting(self, name: str) -> Any:
        """The value the body holds now."""
        return self.tree.get_child_by_name(name).get_value()

    def _check(self, method: str) -> None:
        if not self.plugged:
            raise GPhoto2Error(GP_ERROR_IO)
        pending = self.faults.get(method)
        if pending:
            raise GPhoto2Error(pending.pop(0))

    def _apply(self, name: str, value: Any) -> None:
        widget = self.tree.get_child_by_name(name)
        if widget.get_readonly():
            raise GPhoto2Error(GP_ERROR_NOT_SUPPORTED)
        choosing = widget.get_type() in (
            WIDGET_TYPES["GP_WIDGET_RADIO"],
            WIDGET_TYPES["GP_WIDGET_MENU"],
        )
        if choosing and value not in widget._choices:
            raise GPhoto2Error(GP_ERROR_BAD_PARAMETERS)
        widget._value = value

    def _release(self) -> tuple[str, str]:
        if self.card_capacity is not None and len(self.card) >= self.card_capacity:
            raise GPhoto2Error(GP_ERROR_NO_SPACE)
        self.actuations += 1
        counter = self.tree._find(self.counter_widget) if self.counter_widget else None
        if counter is not None:
            counter._value = str(int(counter._value) + 1)
        quality = self._quality()
        extension = ".JPG" if quality is not None and "RAW" not in quality.upper() else None
        name = f"IMG_{self.actuations:04d}{extension or self.extension}"
        data = self.payload(self) if callable(self.payload) else self.payload
        self.card[(self.folder, name)] = bytes(data)
        return self.folder, name

    def _quality(self) -> str | None:
        for name in ("imageformat", "imagequality"):
            found = self.tree._find(name)
            if found is not None:
                return str(found._value)
        return None


# --------------------------------------------------------------------------- the module


class CameraList:
    """``gphoto2.CameraList``: (name, value) pairs, read by index."""

    def __init__(self) -> None:
        self._items: list[tuple[str, str]] = []

    def append(self, name: str, value: str) -> None:
        self._items.append((name, value))

    def count(self) -> int:
        return len(self._items)

    def get_name(self, index: int) -> str:
        return self._items[index][0]

    def get_value(self, index: int) -> str:
        return self._items[index][1]

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, index: int) -> tuple[str, str]:
        return self._items[index]


@dataclass(frozen=True)
class GPPortInfo:
    """``gphoto2.GPPortInfo``."""

    path: str

    def get_path(self) -> str:
        return self.path

    def get_name(self) -> str:
        return "Universal Serial Bus" if self.path.startswith("usb:") else self.path


@dataclass(frozen=True)
class CameraAbilities:
    """``gphoto2.CameraAbilities`` (the fields the driver hands back)."""

    model: str
    id: str = "PTP"


@dataclass(frozen=True)
class CameraFilePath:
    """``gphoto2.CameraFilePath``: where a capture lies on the camera."""

    folder: str
    name: str


class CameraFile:
    """``gphoto2.CameraFile``: a downloaded file."""

    def __init__(self, name: str, data: bytes) -> None:
        self._name = name
        self._data = data

    def get_name(self) -> str:
        return self._name

    def get_data_and_size(self) -> bytes:
        return self._data

    def save(self, filename: str) -> None:
        try:
            Path(filename).write_bytes(self._data)
        except OSError:
            raise GPhoto2Error(ERRORS["GP_ERROR_OS_FAILURE"][0]) from None


class FakeGphoto2:
    """The gphoto2 module as the driver sees it, with ``bodies`` attached to its USB bus.

    Attributes
    ----------
    bodies:
        The attached cameras.
    calls:
        ``(method, port, *args)`` for every call a camera received, in order.
    cameras:
        Every ``Camera()`` made.
    """

    GPhoto2Error = GPhoto2Error
    CameraWidget = CameraWidget
    CameraList = CameraList
    CameraFile = CameraFile
    CameraFilePath = CameraFilePath

    def __init__(self, bodies: Sequence[FakeBody] = ()) -> None:
        for name, (code, _) in ERRORS.items():
            setattr(self, name, code)
        for name, value in {**WIDGET_TYPES, **OTHER_CONSTANTS}.items():
            setattr(self, name, value)
        self.bodies = list(bodies)
        self.calls: list[tuple[Any, ...]] = []
        self.cameras: list[Any] = []
        self.Camera = type("Camera", (_Camera,), {"_gp": self})
        self.PortInfoList = type("PortInfoList", (_PortInfoList,), {"_gp": self})
        self.CameraAbilitiesList = type(
            "CameraAbilitiesList", (_CameraAbilitiesList,), {"_gp": self}
        )

    def body(self, port: str) -> FakeBody:
        for body in self.bodies:
            if body.port == port:
                return body
        raise KeyError(port)


class _PortInfoList:
    """``gphoto2.PortInfoList``: the ports libgphoto2 knows (``usb:BUS,DEV`` for each body)."""

    _gp: FakeGphoto2

    def __init__(self) -> None:
        self._ports: list[GPPortInfo] = []

    def load(self) -> None:
        self._ports = [GPPortInfo(p) for p in ("ptpip:", "ip:", "serial:", "usb:")]

    def count(self) -> int:
        return len(self._ports)

    def lookup_path(self, path: str) -> int:
        # like libgphoto2: a specific usb:BUS,DEV path is added under the generic usb: entry
        for k, info in enumerate(self._ports):
            if info.path == path:
                return k
        if path.startswith("usb:") and any(p.path == "usb:" for p in self._ports):
            self._ports.append(GPPortInfo(path))
            return len(self._ports) - 1
        raise GPhoto2Error(GP_ERROR_UNKNOWN_PORT)

    def __getitem__(self, index: int) -> GPPortInfo:
        return self._ports[index]

    def __len__(self) -> int:
        return len(self._ports)


class _CameraAbilitiesList:
    """``gphoto2.CameraAbilitiesList``: the camera drivers libgphoto2 knows."""

    _gp: FakeGphoto2
    KNOWN = ("Canon EOS 5D Mark III", "Canon EOS R5", "Nikon DSC D850", "Sony Alpha-A7 III")

    def __init__(self) -> None:
        self._models: list[str] = []

    def load(self, context: Any = None) -> None:
        self._models = sorted({*self.KNOWN, *(b.model for b in self._gp.bodies)})

    def count(self) -> int:
        return len(self._models)

    def lookup_model(self, model: str) -> int:
        try:
            return self._models.index(model)
        except ValueError:
            raise GPhoto2Error(GP_ERROR_MODEL_NOT_FOUND) from None

    def __getitem__(self, index: int) -> CameraAbilities:
        return CameraAbilities(self._models[index])

    def __len__(self) -> int:
        return len(self._models)


class _Camera:
    """``gphoto2.Camera``: a connection to one body."""

    _gp: FakeGphoto2

    def __init__(self) -> None:
        self._port: str | None = None
        self._abilities: CameraAbilities | None = None
        self._body: FakeBody | None = None
        self.exited = False
        self._gp.cameras.append(self)

    @classmethod
    def autodetect(cls, context: Any = None) -> CameraList:
        listed = CameraList()
        for body in cls._gp.bodies:
            if body.plugged:
                listed.append(body.model, body.port)
        return listed

    def _log(self, method: str, *args: Any) -> None:
        self._gp.calls.append((method, self._port, *args))

    def _connected(self, method: str) -> FakeBody:
        if self._body is None:
            raise GPhoto2Error(ERRORS["GP_ERROR"][0])
        self._body._check(method)
        return self._body

    def set_port_info(self, info: GPPortInfo) -> None:
        self._port = info.get_path()

    def set_abilities(self, abilities: CameraAbilities) -> None:
        self._abilities = abilities

    def init(self, context: Any = None) -> None:
        self._log("init")
        plugged = [b for b in self._gp.bodies if b.plugged]
        if self._port is None:  # libgphoto2 takes the first camera it detects
            body = plugged[0] if plugged else None
        else:
            body = next((b for b in plugged if b.port == self._port), None)
        if body is None:
            raise GPhoto2Error(GP_ERROR_MODEL_NOT_FOUND)
        if body.held_elsewhere:
            raise GPhoto2Error(GP_ERROR_IO_USB_CLAIM)
        body._check("init")
        self._port = body.port
        self._body = body

    def exit(self, context: Any = None) -> None:
        self._log("exit")
        self.exited = True
        self._body = None

    def get_config(self, context: Any = None) -> CameraWidget:
        self._log("get_config")
        return copy.deepcopy(self._connected("get_config").tree)

    def set_config(self, window: CameraWidget, context: Any = None) -> None:
        self._log("set_config")
        body = self._connected("set_config")
        stack = [window]
        while stack:
            widget = stack.pop()
            if widget.changed():
                body._apply(widget.get_name(), widget.get_value())
            stack.extend(widget._children)

    def get_single_config(self, name: str, context: Any = None) -> CameraWidget:
        self._log("get_single_config", name)
        body = self._connected("get_single_config")
        return copy.deepcopy(body.tree.get_child_by_name(name))

    def set_single_config(self, name: str, widget: CameraWidget, context: Any = None) -> None:
        self._log("set_single_config", name, widget.get_value())
        self._connected("set_single_config")._apply(name, widget.get_value())

    def capture(self, type: int, context: Any = None) -> CameraFilePath:
        self._log("capture", type)
        body = self._connected("capture")
        if type != OTHER_CONSTANTS["GP_CAPTURE_IMAGE"]:
            raise GPhoto2Error(GP_ERROR_NOT_SUPPORTED)
        folder, name = body._release()
        return CameraFilePath(folder, name)

    def file_get(
        self,
        folder: str,
        file: str,
        type: int,
        camera_file: Any = None,
        context: Any = None,
    ) -> CameraFile:
        self._log("file_get", folder, file, type)
        body = self._connected("file_get")
        if (folder, file) not in body.card:
            raise GPhoto2Error(ERRORS["GP_ERROR_FILE_NOT_FOUND"][0])
        return CameraFile(file, body.card[(folder, file)])

    def file_delete(self, folder: str, file: str, context: Any = None) -> None:
        self._log("file_delete", folder, file)
        body = self._connected("file_delete")
        if body.card.pop((folder, file), None) is None:
            raise GPhoto2Error(ERRORS["GP_ERROR_FILE_NOT_FOUND"][0])
