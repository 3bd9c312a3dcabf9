"""The tethered-camera driver against FakeGphoto2, a fake of the gphoto2 bindings.

A physical camera cannot exist in CI: the driver is exercised at the bindings'
own boundary (``tests/support/fake_gphoto2.py``), whose names, constants and
signatures are checked here against the real ``gphoto2`` module.
"""

from __future__ import annotations

import inspect
import logging
import re
import sys
from pathlib import Path
from typing import Any

import pytest
from support import fake_gphoto2 as fake
from support.fake_gphoto2 import FakeBody, FakeGphoto2, canon_tree, nikon_tree, radio, text

from drivers.gphoto2 import (
    Gphoto2Camera,
    nearest_choice,
    parse_f_number,
    parse_iso,
    parse_seconds,
    raw_choice,
)
from gonio.config import Gphoto2CameraConfig
from gonio.errors import CaptureError, CommError, ConfigError

CANON = "Canon EOS 5D Mark III"
NIKON = "Nikon DSC D850"
SERIAL = "012345678901"


def canon(serial: str = SERIAL, port: str = "usb:001,005", **tree: Any) -> FakeBody:
    return FakeBody(CANON, port, canon_tree(serial, **tree))


def config(**kw: Any) -> Gphoto2CameraConfig:
    return Gphoto2CameraConfig(**{"kind": "gphoto2", "serial": SERIAL, **kw})


def connect(gp: FakeGphoto2, **kw: Any) -> Gphoto2Camera:
    return Gphoto2Camera(config(**kw), gp)


class Trigger:
    """An on_trigger that notes itself in the fake's call log (to check the order)."""

    def __init__(self, gp: FakeGphoto2) -> None:
        self.gp = gp
        self.calls = 0

    def __call__(self) -> None:
        self.calls += 1
        self.gp.calls.append(("on_trigger", None))


# --------------------------------------------------------------------------- the fake itself


def _real_params(method: Any) -> list[str]:
    """Parameter names from a SWIG method's docstring, e.g. ``file_get(self, folder, ...)``."""
    first = (method.__doc__ or "").strip().splitlines()[0]
    inside = re.match(r"\w+\((.*?)\)", first)
    assert inside, first
    return [p.strip() for p in inside.group(1).split(",") if p.strip() not in ("", "self")]


def test_the_fake_has_the_real_bindings_names_constants_and_signatures() -> None:
    import gphoto2 as real  # in the test extra: a missing install fails here, never skips

    gp = FakeGphoto2()
    for name, (code, message) in fake.ERRORS.items():
        assert getattr(real, name) == code == getattr(gp, name), name
        assert real.GPhoto2Error(code).string == message
        assert gp.GPhoto2Error(code).code == real.GPhoto2Error(code).code == code
    for name, value in {**fake.WIDGET_TYPES, **fake.OTHER_CONSTANTS}.items():
        assert getattr(real, name) == value == getattr(gp, name), name
    pairs = [
        (gp.Camera, real.Camera),
        (fake.CameraWidget, real.CameraWidget),
        (fake.CameraFile, real.CameraFile),
        (fake.CameraList, real.CameraList),
        (gp.PortInfoList, real.PortInfoList),
        (gp.CameraAbilitiesList, real.CameraAbilitiesList),
    ]
    for ours, theirs in pairs:
        methods = [n for n in dir(ours) if not n.startswith("_") and callable(getattr(ours, n))]
        assert methods, ours
        for name in methods:
            assert hasattr(theirs, name), f"{theirs.__name__} has no {name}"
            mine = [
                p
                for p in inspect.signature(getattr(ours, name)).parameters
                if p not in ("self", "cls")
            ]
            assert mine == _real_params(getattr(theirs, name)), f"{ours.__name__}.{name}"
    for name in ("GPPortInfo", "CameraAbilities", "CameraFilePath"):
        assert hasattr(real, name)
    assert {"folder", "name"} <= set(dir(real.CameraFilePath))
    assert {"get_path", "get_name"} <= set(dir(real.GPPortInfo))


def test_the_fake_searches_the_whole_tree_and_refuses_an_absent_widget_like_libgphoto2() -> None:
    tree = canon_tree(SERIAL)
    assert tree.get_child_by_name("eosserialnumber").get_value() == SERIAL
    with pytest.raises(fake.GPhoto2Error) as caught:
        tree.get_child_by_name("no-such-widget")
    assert caught.value.code == fake.GP_ERROR_BAD_PARAMETERS


# --------------------------------------------------------------------------- parsing


@pytest.mark.parametrize(
    ("choice", "seconds"),
    [
        ("1/250", 0.004),
        ("1/8000", 1 / 8000),
        ("0.5", 0.5),
        ("30", 30.0),
        ('1"', 1.0),
        ('30"', 30.0),
        ('1"3', 1.3),
        ("2s", 2.0),
        ("10/25", 0.4),
        ("bulb", None),
        ("Bulb", None),
        ("Time", None),
        ("x 1/200", None),
        ("auto", None),
        ("1/0", None),
    ],
)
def test_shutter_speed_choices_are_read_as_seconds_and_the_rest_skipped(
    choice: str, seconds: float | None
) -> None:
    got = parse_seconds(choice)
    assert got == (None if seconds is None else pytest.approx(seconds))


def test_iso_and_aperture_choices_are_read_and_auto_is_skipped() -> None:
    assert [parse_iso(c) for c in ("100", "ISO 3200", "Auto", "Auto ISO", "H1")] == [
        100,
        3200,
        None,
        None,
        None,
    ]
    assert [parse_f_number(c) for c in ("5.6", "f/8", "F11", "implicit auto", "f/")] == [
        5.6,
        8.0,
        11.0,
        None,
        None,
    ]


def test_the_nearest_choice_is_nearest_in_log_space_and_a_tie_goes_to_the_shorter() -> None:
    speeds = ["bulb", "1/1000", "1/500", "1/250", "1/125"]
    # 1/600 s is nearer 1/500 than 1/1000 in log space (and in linear space too)...
    assert nearest_choice(speeds, 1 / 600, parse_seconds) == ("1/500", pytest.approx(0.002))
    # ... but 0.0014 s is nearer 1/1000 in stops, though nearer 1/500 in seconds
    assert nearest_choice(speeds, 0.0014, parse_seconds)[0] == "1/1000"  # type: ignore[index]
    assert nearest_choice(speeds, (0.001 * 0.002) ** 0.5, parse_seconds)[0] == "1/1000"  # type: ignore[index]
    assert nearest_choice(speeds, 120.0, parse_seconds)[0] == "1/125"  # type: ignore[index]
    assert nearest_choice(["bulb", "auto"], 1.0, parse_seconds) is None


def test_only_a_raw_only_full_size_format_counts_as_raw() -> None:
    assert raw_choice(["Large Fine JPEG", "RAW + Large Fine JPEG", "mRAW", "RAW"]) == "RAW"
    assert raw_choice(["JPEG Fine", "NEF (Raw)", "NEF+Fine"]) == "NEF (Raw)"
    assert raw_choice(["Large Fine JPEG", "RAW + Large Fine JPEG", "sRAW", "mRAW"]) is None


# --------------------------------------------------------------------------- finding the body


def test_the_camera_is_found_by_model_among_several() -> None:
    gp = FakeGphoto2(
        [
            FakeBody(NIKON, "usb:001,004", nikon_tree("3001234"), extension=".NEF"),
            canon(port="usb:001,007"),
        ]
    )
    camera = connect(gp, model=CANON)
    assert (camera.model, camera.port, camera.body_serial) == (CANON, "usb:001,007", SERIAL)
    assert [c for c in gp.calls if c[0] == "init"] == [("init", "usb:001,007")]  # Nikon untouched
    camera.close()


def test_two_bodies_of_one_model_are_told_apart_by_serial_and_the_other_is_released() -> None:
    gp = FakeGphoto2([canon("999000111222", "usb:001,004"), canon(SERIAL, "usb:001,005")])
    camera = connect(gp)
    assert (camera.port, camera.serial, camera.label) == (
        "usb:001,005",
        SERIAL,
        f"{CANON} (serial {SERIAL})",
    )
    first, second = gp.cameras
    assert first.exited
    assert not second.exited
    camera.close()
    assert second.exited


def test_a_serial_is_matched_ignoring_case_blanks_and_leading_zeros() -> None:
    gp = FakeGphoto2([canon(" 0012345678901 ")])
    with connect(gp, serial="12345678901") as camera:
        assert camera.serial == "12345678901"  # the ledger's key stays the rig file's


def test_a_body_whose_serial_is_not_the_rig_files_is_refused_naming_both(tmp_path: Path) -> None:
    gp = FakeGphoto2([canon("555444333222")])
    with pytest.raises(ConfigError) as caught:
        Gphoto2Camera(config(), gp, source=tmp_path / "rig.toml")
    message = str(caught.value)
    assert "\n" not in message
    assert str(tmp_path / "rig.toml") in message
    assert "'555444333222'" in message
    assert f"'{SERIAL}'" in message
    assert CANON in message
    assert "usb:001,005" in message
    assert "ledger" in message
    assert gp.cameras[0].exited


def test_a_body_that_reports_no_serial_is_refused_unless_the_rig_file_trusts_itself() -> None:
    bare = FakeBody(CANON, "usb:001,005", canon_tree(None))
    with pytest.raises(ConfigError, match=r"reports no serial number.*allow_unreported_serial"):
        connect(FakeGphoto2([bare]))
    with connect(FakeGphoto2([bare]), allow_unreported_serial=True) as camera:
        assert camera.body_serial is None
        assert camera.serial == SERIAL


def test_no_camera_attached_is_one_line_saying_what_to_check() -> None:
    with pytest.raises(CommError, match=r"no camera is attached.*USB cable.*gvfs"):
        connect(FakeGphoto2([]))


def test_a_model_that_is_not_attached_lists_what_is() -> None:
    gp = FakeGphoto2([canon()])
    with pytest.raises(CommError, match=r"camera.model: no 'Sony Alpha-A7 III'.*Canon EOS 5D"):
        connect(gp, model="Sony Alpha-A7 III")


def test_a_camera_held_by_another_program_says_to_close_it() -> None:
    body = canon()
    body.held_elsewhere = True
    with pytest.raises(CommError) as caught:
        connect(FakeGphoto2([body]))
    message = str(caught.value)
    assert "Could not claim the USB device" in message
    assert "-53" in message
    assert "gvfs-gphoto2-volume-monitor" in message
    assert "another gphoto2" in message


def test_a_failure_while_connecting_is_a_comm_error_and_releases_the_camera() -> None:
    body = canon()
    body.fail("set_single_config", fake.GP_ERROR_IO)
    gp = FakeGphoto2([body])
    with pytest.raises(CommError, match=r"configuring the camera failed: I/O problem.*USB cable"):
        connect(gp)
    assert gp.cameras[0].exited


def test_the_missing_gphoto2_package_is_one_line_naming_the_extra(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setitem(sys.modules, "gphoto2", None)  # as if it were not installed
    with pytest.raises(ConfigError) as caught:
        Gphoto2Camera(config(), source=tmp_path / "rig.toml")
    message = str(caught.value)
    assert "\n" not in message
    assert "pip install 'gonio[camera]'" in message
    assert message.startswith(f"{tmp_path / 'rig.toml'}: camera.kind")


# --------------------------------------------------------------------------- settings


def test_the_nearest_speed_iso_and_aperture_are_set_and_reported(tmp_path: Path) -> None:
    body = canon()
    gp = FakeGphoto2([body])
    with connect(gp, aperture=7.1) as camera:
        assert camera.aperture == 8.0
        assert body.setting("aperture") == "8"
        assert camera.nearest_settings(0.003, 150) == (pytest.approx(0.004), 200)
        info = camera.capture(0.003, 150, tmp_path / "f.dng", Trigger(gp))
    assert (body.setting("shutterspeed"), body.setting("iso")) == ("1/250", "200")
    assert (info.exposure_s, info.iso) == (pytest.approx(0.004), 200)  # what was set, not asked
    assert body.setting("imageformat") == "RAW"


def test_a_long_exposure_gets_the_longest_timed_speed_never_bulb(tmp_path: Path) -> None:
    body = canon()
    gp = FakeGphoto2([body])
    with connect(gp) as camera:
        info = camera.capture(300.0, 100, tmp_path / "f.dng", Trigger(gp))
    assert body.setting("shutterspeed") == "30"
    assert info.exposure_s == 30.0


def test_a_nikon_uses_shutterspeed2_f_number_and_imagequality(tmp_path: Path) -> None:
    body = FakeBody(NIKON, "usb:002,003", nikon_tree("3001234"), extension=".NEF")
    gp = FakeGphoto2([body])
    with connect(gp, serial="3001234", aperture=5.6) as camera:
        info = camera.capture(1 / 200, 100, tmp_path / "f.dng", Trigger(gp))
    assert body.setting("shutterspeed") == "x 1/200"  # untouched: it holds no times
    assert (body.setting("shutterspeed2"), body.setting("f-number")) == ("1/250", "f/5.6")
    assert body.setting("imagequality") == "NEF (Raw)"
    assert info.path == tmp_path / "f.nef"
    assert info.exposure_s == pytest.approx(0.004)


def test_an_exposure_the_body_will_not_let_gonio_set_says_to_turn_the_dial_to_m() -> None:
    body = canon(speeds=fake.CANON_SPEEDS)
    body.tree.get_child_by_name("shutterspeed")._readonly = True
    with pytest.raises(CaptureError, match=r"shutterspeed is read-only.*mode dial.*M"):
        connect(FakeGphoto2([body]))


def test_raw_that_cannot_be_selected_is_refused_with_the_formats_offered() -> None:
    body = canon(formats=("Large Fine JPEG", "RAW + Large Fine JPEG", "sRAW"))
    gp = FakeGphoto2([body])
    with pytest.raises(CaptureError) as caught:
        connect(gp)
    message = str(caught.value)
    assert "offers no RAW-only format" in message
    assert "'RAW + Large Fine JPEG'" in message
    assert gp.cameras[0].exited


def test_an_aperture_for_a_lens_the_body_cannot_set_is_refused() -> None:
    body = canon(apertures=("implicit auto",))
    with pytest.raises(CaptureError, match=r"sets aperture = 8 .*remove \[camera\] aperture"):
        connect(FakeGphoto2([body]), aperture=8.0)


# --------------------------------------------------------------------------- capturing


def test_on_trigger_is_called_once_just_before_the_release(tmp_path: Path) -> None:
    body = canon()
    gp = FakeGphoto2([body])
    trigger = Trigger(gp)
    with connect(gp) as camera:
        gp.calls.clear()
        camera.capture(1 / 60, 100, tmp_path / "f.dng", trigger)
    names = [c[0] for c in gp.calls]
    assert trigger.calls == 1
    assert body.actuations == 1
    assert names.index("on_trigger") + 1 == names.index("capture")
    assert "set_single_config" not in names[names.index("on_trigger") :]


def test_the_file_keeps_the_camera_extension_and_the_path_returned_says_so(tmp_path: Path) -> None:
    body = canon()
    body.payload = b"II*\x00 the body's CR2"
    gp = FakeGphoto2([body])
    with connect(gp) as camera:
        info = camera.capture(1 / 60, 100, tmp_path / "pose-00003-1.dng", Trigger(gp))
    assert info.path == tmp_path / "pose-00003-1.cr2"
    assert info.path.read_bytes() == b"II*\x00 the body's CR2"
    assert not (tmp_path / "pose-00003-1.dng").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pose-00003-1.cr2"]  # no partial left
    assert (info.shutter, info.fired) == ("mechanical", True)


@pytest.mark.parametrize("delete", [True, False])
def test_a_frame_is_deleted_from_the_card_only_when_configured(
    tmp_path: Path, delete: bool
) -> None:
    body = canon()
    gp = FakeGphoto2([body])
    with connect(gp, delete_from_card=delete) as camera:
        camera.capture(1 / 60, 100, tmp_path / "f.dng", Trigger(gp))
    assert len(body.card) == (0 if delete else 1)
    assert any(c[0] == "file_delete" for c in gp.calls) == delete


def test_a_delete_that_fails_is_a_warning_not_a_lost_frame(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    body = canon()
    body.fail("file_delete", fake.GP_ERROR_CAMERA_BUSY)
    gp = FakeGphoto2([body])
    with connect(gp) as camera, caplog.at_level(logging.WARNING, logger="drivers.gphoto2"):
        info = camera.capture(1 / 60, 100, tmp_path / "f.dng", Trigger(gp))
        assert info.path.exists()
        assert camera.delete_failures == 1
    assert "could not delete" in caplog.text


def test_a_download_failure_after_the_release_is_counted_and_names_the_camera(
    tmp_path: Path,
) -> None:
    body = canon()
    body.fail("file_get", fake.GP_ERROR_IO)
    gp = FakeGphoto2([body])
    trigger = Trigger(gp)
    with connect(gp) as camera, pytest.raises(CaptureError) as caught:
        camera.capture(1 / 60, 100, tmp_path / "f.dng", trigger)
    message = str(caught.value)
    assert trigger.calls == 1
    assert body.actuations == 1
    assert f"{CANON} (serial {SERIAL})" in message
    assert "downloading" in message
    assert "counted" in message
    assert "USB cable" in message
    assert len(body.card) == 1
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    ("code", "advice"),
    [
        (fake.GP_ERROR_CAMERA_BUSY, "close whatever else uses it (gvfs-gphoto2-volume-monitor"),
        (fake.GP_ERROR_IO, "check the USB cable and the camera's power"),
        (fake.GP_ERROR_MODEL_NOT_FOUND, "check the USB cable"),
        (fake.GP_ERROR_NO_SPACE, "free space on the card, or set [camera] delete_from_card"),
        (fake.GP_ERROR_TIMEOUT, "did not answer in time"),
    ],
)
def test_busy_disconnected_and_card_full_each_say_what_to_do(
    tmp_path: Path, code: int, advice: str
) -> None:
    body = canon()
    body.fail("capture", code)
    gp = FakeGphoto2([body])
    trigger = Trigger(gp)
    with connect(gp) as camera, pytest.raises(CaptureError) as caught:
        camera.capture(1 / 60, 100, tmp_path / "f.dng", trigger)
    message = str(caught.value)
    assert "\n" not in message
    assert f"serial {SERIAL}" in message
    assert CANON in message
    assert advice in message
    assert f"gphoto2 error {code}" in message
    assert trigger.calls == 1
    assert "counted in the ledger" in message


def test_a_failure_before_the_release_does_not_call_on_trigger(tmp_path: Path) -> None:
    body = canon()
    gp = FakeGphoto2([body])
    trigger = Trigger(gp)
    with connect(gp) as camera:
        body.fail("set_single_config", fake.GP_ERROR_CAMERA_BUSY)
        with pytest.raises(CaptureError, match="setting the exposure failed: I/O in progress"):
            camera.capture(1 / 1000, 100, tmp_path / "f.dng", trigger)
        with pytest.raises(CaptureError, match="exposure -1"):
            camera.capture(-1.0, 100, tmp_path / "f.dng", trigger)
    assert trigger.calls == 0
    assert body.actuations == 0


def test_a_camera_unplugged_between_frames_fails_before_the_next_trigger(tmp_path: Path) -> None:
    body = canon()
    gp = FakeGphoto2([body])
    trigger = Trigger(gp)
    with connect(gp) as camera:
        camera.capture(1 / 60, 100, tmp_path / "a.dng", trigger)
        body.plugged = False
        with pytest.raises(CaptureError, match="USB cable"):
            camera.capture(1 / 60, 100, tmp_path / "b.dng", trigger)  # same settings as before
    assert trigger.calls == 1


def test_after_a_full_card_later_captures_are_refused_before_the_trigger(tmp_path: Path) -> None:
    body = canon()
    body.card_capacity = 1
    gp = FakeGphoto2([body])
    trigger = Trigger(gp)
    with connect(gp, delete_from_card=False) as camera:
        camera.capture(1 / 60, 100, tmp_path / "a.dng", trigger)
        with pytest.raises(CaptureError, match="Not enough free space"):
            camera.capture(1 / 60, 100, tmp_path / "b.dng", trigger)
        with pytest.raises(CaptureError, match=r"card was full.*nothing was released"):
            camera.capture(1 / 60, 100, tmp_path / "c.dng", trigger)
    assert trigger.calls == 2
    assert body.actuations == 1


def test_with_delete_from_card_a_small_card_never_fills(tmp_path: Path) -> None:
    body = canon()
    body.card_capacity = 1
    gp = FakeGphoto2([body])
    with connect(gp) as camera:
        for k in range(3):
            camera.capture(1 / 60, 100, tmp_path / f"{k}.dng", Trigger(gp))
    assert body.actuations == 3


def test_a_jpeg_delivered_anyway_is_a_capture_error_after_the_trigger(tmp_path: Path) -> None:
    body = canon(formats=None)  # a body with no image-format widget
    body.extension = ".JPG"
    gp = FakeGphoto2([body])
    trigger = Trigger(gp)
    with connect(gp) as camera, pytest.raises(CaptureError, match=r"IMG_0001.JPG, not a RAW"):
        camera.capture(1 / 60, 100, tmp_path / "f.dng", trigger)
    assert trigger.calls == 1
    assert not list(tmp_path.iterdir())


def test_an_on_trigger_that_fails_releases_nothing(tmp_path: Path) -> None:
    body = canon()
    gp = FakeGphoto2([body])

    def refuse() -> None:
        raise RuntimeError("ledger unavailable")

    with connect(gp) as camera, pytest.raises(RuntimeError, match="ledger unavailable"):
        camera.capture(1 / 60, 100, tmp_path / "f.dng", refuse)
    assert body.actuations == 0


# --------------------------------------------------------------------------- counter and shutter


def test_the_body_counter_is_shown_and_a_disagreement_noted_never_adopted(
    tmp_path: Path,
) -> None:
    body = canon(counter=20000)
    gp = FakeGphoto2([body])
    with connect(gp) as camera:
        assert camera.shutter_count == 20000
        camera.capture(1 / 60, 100, tmp_path / "f.dng", Trigger(gp))
        assert camera.shutter_count == 20001  # read fresh from the body
        assert camera.counter_note(20001) is None
        note = camera.counter_note(150)
    assert note is not None
    assert "\n" not in note
    assert "reads 20001" in note
    assert "counts 150" in note
    assert "+19851" in note
    assert "ledger stays the authority" in note
    assert f"set-count {SERIAL}" in note


def test_a_body_without_a_counter_reports_none_and_notes_nothing() -> None:
    with connect(FakeGphoto2([canon(counter=None)])) as camera:
        assert camera.shutter_count is None
        assert camera.counter_note(42) is None


@pytest.mark.parametrize(
    ("widget", "rig_says", "fires"),
    [
        (None, "electronic", "electronic"),
        (None, "mechanical", "mechanical"),
        (
            radio("shuttertype", "Electronic", ("Mechanical", "Electronic")),
            "mechanical",
            "electronic",
        ),
        (radio("silentmode", "Off", ("Off", "On")), "electronic", "mechanical"),
        (text("shuttermode", "something else"), "electronic", "electronic"),
    ],
)
def test_the_shutter_is_as_the_body_reports_it_or_the_rig_file_says(
    tmp_path: Path, widget: Any, rig_says: str, fires: str
) -> None:
    body = canon(extra=[widget] if widget is not None else [])
    gp = FakeGphoto2([body])
    with connect(gp, shutter=rig_says) as camera:
        info = camera.capture(1 / 60, 100, tmp_path / "f.dng", Trigger(gp))
    assert camera.shutter == info.shutter == fires


def test_close_calls_exit_once_and_a_closed_camera_captures_nothing(tmp_path: Path) -> None:
    gp = FakeGphoto2([canon()])
    camera = connect(gp)
    camera.close()
    camera.close()
    assert [c[0] for c in gp.calls].count("exit") == 1
    with pytest.raises(CaptureError, match="closed"):
        camera.capture(1 / 60, 100, tmp_path / "f.dng", Trigger(gp))


def test_from_rig_reads_the_camera_table_and_names_the_rig_file(tmp_path: Path) -> None:
    from gonio.config import load_rig

    text_ = (
        Path(__file__).resolve().parents[2] / "configs" / "rigs" / "lab-example.toml"
    ).read_text()
    rig_path = tmp_path / "lab.toml"
    rig_path.write_text(text_.replace("CHANGE-ME-BODY-SERIAL", SERIAL))
    rig = load_rig(rig_path)
    with Gphoto2Camera.from_rig(rig, FakeGphoto2([canon()])) as camera:
        assert (camera.serial, camera.source) == (SERIAL, rig_path)
    with pytest.raises(ConfigError, match=r"camera\.serial: the rig file says 'X'"):
        Gphoto2Camera.from_rig(load_rig(_with(rig_path, SERIAL, "X")), FakeGphoto2([canon()]))


def _with(path: Path, old: str, new: str) -> Path:
    out = path.with_name(f"{path.stem}-2.toml")
    out.write_text(path.read_text().replace(old, new))
    return out


# --------------------------------------------------------------------------- in the rig

REPO = Path(__file__).resolve().parents[2]
SIM_RIG = REPO / "configs" / "rigs" / "sim.toml"
SCENES = REPO / "configs" / "scenes"
SIM_CAMERA = '[camera]\nkind = "sim"\nserial = "SIM-0001"'


def gphoto2_rig(tmp_path: Path, extra: str = "") -> Path:
    """The simulated rig's servos and light with a tethered camera."""
    text_ = SIM_RIG.read_text().replace("time_scale = 10.0", "time_scale = 40.0")
    assert SIM_CAMERA in text_
    text_ = text_.replace(SIM_CAMERA, f'[camera]\nkind = "gphoto2"\nserial = "{SERIAL}"{extra}')
    path = tmp_path / "rig.toml"
    path.write_text(text_)
    return path


def test_open_devices_opens_the_tethered_camera_with_simulated_servos_and_light(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from gonio.connect import SimulatedLight, SimulatedServoBus, open_devices
    from gonio.rig import Rig

    gp = FakeGphoto2([canon()])
    monkeypatch.setitem(sys.modules, "gphoto2", gp)  # what the driver imports
    devices = open_devices(Rig.from_toml(gphoto2_rig(tmp_path, '\nmodel = "Canon EOS"')))
    try:
        assert isinstance(devices.camera, Gphoto2Camera)
        assert isinstance(devices.bus, SimulatedServoBus)
        assert isinstance(devices.light, SimulatedLight)
        assert (devices.simulated, devices.scene, devices.true_calibration) == (False, None, None)
    finally:
        devices.close()
    assert gp.cameras[-1].exited  # closing the devices closes the camera
    assert devices.bus.emulator._stop.is_set()  # type: ignore[attr-defined]


def test_open_devices_with_a_tethered_camera_takes_no_scene_and_needs_the_extra(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from gonio.connect import open_devices
    from gonio.rig import Rig

    rig = Rig.from_toml(gphoto2_rig(tmp_path))
    with pytest.raises(ConfigError, match=r"--scene .*photographs the real sample"):
        open_devices(rig, SCENES / "plastic.toml")
    monkeypatch.setitem(sys.modules, "gphoto2", None)
    with pytest.raises(ConfigError, match=r"pip install 'gonio\[camera\]'"):
        open_devices(rig)


def test_a_tethered_rig_acquires_records_the_camera_files_and_notes_its_counter(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A whole run: the fake body's frames are rendered by the simulated camera at the
    emulator's true joints, so the driver's files go through LibRaw and radiometry."""
    from gonio import acquire
    from gonio.calibration import save_calibration
    from gonio.capture import ShutterLedger
    from gonio.rig import Rig
    from gonio.store import RunStore
    from sim.camera import SimCamera
    from sim.scene import load_scene, true_calibration

    scene = load_scene(SCENES / "plastic.toml")
    body = canon(counter=777)
    gp = FakeGphoto2([body])
    monkeypatch.setitem(sys.modules, "gphoto2", gp)
    opened = acquire.open_devices

    def open_and_couple(rig: Rig, scene_path: Path | None, workdir: Path) -> Any:
        devices = opened(rig, scene_path, workdir)
        render = SimCamera(scene, rig, devices.bus.emulator, devices.light.emulator)  # type: ignore[attr-defined]

        def frame(b: FakeBody) -> bytes:
            out = tmp_path / "rendered.dng"
            exposure = parse_seconds(b.setting("shutterspeed"))
            assert exposure is not None
            render.capture(exposure, int(b.setting("iso")), out, lambda: None)
            return out.read_bytes()

        body.payload = frame
        return devices

    monkeypatch.setattr(acquire, "open_devices", open_and_couple)
    rig_path = gphoto2_rig(tmp_path)
    calibration = true_calibration(
        scene,
        Rig.from_toml(rig_path).config.arms.light.distance,  # type: ignore[union-attr]
        tmp_path / "calibration",
    )
    calib_path = save_calibration(calibration, tmp_path / "calibration" / "calibration.toml")
    plan = tmp_path / "plan.toml"
    plan.write_text(
        "[plan]\nname = 'two'\n[sampling]\nscheme = 'list'\n"
        "pairs_deg = [[30.0, 0.0, 30.0, 180.0], [45.0, 0.0, 20.0, 180.0]]\n"
        "[timing]\nsettle_s = 0.1\nexposure_s = 0.0011\nframes_per_pose = 1\n"
        "frame_overhead_s = 0.1\n"
    )
    ledger = tmp_path / "ledger.sqlite"
    outcome = acquire.start(
        rig_path=rig_path,
        plan_path=plan,
        out=tmp_path / "run",
        calibration_path=calib_path,
        sample_size_mm=scene.sample_size_m * 1e3,
        ledger=ledger,
    )
    assert outcome.status == "complete"
    assert outcome.samples > 0
    assert any("shutter counter reads 777, the ledger counts 0" in n for n in outcome.notes)
    with RunStore.open(outcome.run, readonly=True) as store:
        captures = store.captures()
        run_id = store.meta["run_id"]
        assert store.integrity_check(verify_files=True) == []
    assert len(captures) == 2
    assert {Path(c.file).suffix for c in captures} == {".cr2"}
    assert [c.exposure_s for c in captures] == [0.001, 0.001]  # 1/1000 as set, not 0.0011
    with ShutterLedger(ledger) as book:
        assert book.body(SERIAL).actuations == 2  # the body's 777 was shown, not adopted
        files = [a.file for a in book.run_actuations(run_id)]
    assert all(f is not None and f.endswith(".cr2") for f in files)
    assert body.actuations == 2
    assert not body.card


# --------------------------------------------------------------------------- the smoke test


def _dng(tmp_path: Path, level: int) -> bytes:
    import numpy as np

    from gonio.dng import write_dng

    path = write_dng(
        tmp_path / "frame.dng",
        np.full((32, 48), level, dtype=np.uint16),
        cfa="RGGB",
        black_level=(512, 512, 512),
        white_level=16383,
        camera_model="Canon EOS 5D Mark III",
    )
    return path.read_bytes()


def test_the_smoke_test_takes_one_frame_only_when_confirmed_and_counts_it(
    tmp_path: Path,
) -> None:
    from drivers.smoke_gphoto2 import smoke
    from gonio.capture import ShutterLedger

    body = canon(counter=4242)
    body.payload = _dng(tmp_path, 512 + 1587)  # ~0.1 of full scale above black
    gp = FakeGphoto2([body])
    rig = gphoto2_rig(tmp_path)
    lines: list[str] = []
    kw: dict[str, Any] = {
        "exposure_s": 0.01,
        "iso": 100,
        "out": tmp_path / "smoke",
        "ledger": tmp_path / "ledger.sqlite",
        "say": lines.append,
        "gp": gp,
    }
    assert smoke(rig, confirm=lambda _p: False, **kw) == 1
    assert body.actuations == 0
    assert smoke(rig, confirm=lambda prompt: "ONE frame" in prompt, **kw) == 0
    assert body.actuations == 1
    said = "\n".join(lines)
    assert f"camera: {CANON} on usb:001,005" in said
    assert "shutter counter: 4242" in said
    assert "exposure: 0.008 s at ISO 100 (asked 0.01 s" in said  # 1/125: the nearest offered
    assert "frame: " in said
    assert "smoke.cr2" in said
    level = re.search(r"g (\d\.\d+)", said.splitlines()[-1])
    assert level is not None
    assert float(level.group(1)) == pytest.approx(1587 / (16383 - 512), rel=1e-3)
    with ShutterLedger(tmp_path / "ledger.sqlite") as book:
        assert book.body(SERIAL).actuations == 1  # counted before the release, like a run's
