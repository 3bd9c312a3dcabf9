"""The rig's light: an LED controller on a serial port, speaking a small line protocol.

:class:`SerialLight` implements :class:`gonio.devices.Light` over pyserial.  The
same class drives the reference firmware (``drivers/firmware/led_controller.ino``)
on ``/dev/ttyACM0`` in the lab and the light-controller emulator's pty
(:class:`sim.light.LightControllerEmulator`) in every simulated run.

The protocol (version 1)
------------------------
ASCII lines at 115200 bit/s 8N1 by default, ending in ``\\n`` (a ``\\r`` before
it is ignored), at most 64 bytes.  Every line is framed as::

    <seq> <body>*<CC>

``<seq>`` is a decimal sequence number 1..9999 chosen by the host (0 is
reserved for lines the controller sends unasked); ``<CC>`` is the XOR of every
byte before the ``*``, as two upper-case hex digits (:func:`checksum`), so
``ON`` sent as number 3 is ``3 ON*12``.  The controller answers every well-framed command with one
line carrying the same sequence number: ``OK [values]`` or
``ERR <code> <text>``.  A line that is not framed (no sequence number, no
``*``) is ignored: it has no number to answer with.

===============  =======================================  ==========================
command          effect                                   reply
===============  =======================================  ==========================
``ID?``          identify                                 ``OK GONIO-LED <version>``
``ON``           LED on at the current level              ``OK``
``OFF``          LED off                                  ``OK``
``LEVEL <x>``    set the level, ``x`` in [0, 1]           ``OK``
``TEMP?``        heat-sink temperature                    ``OK <deg C>``
``STATUS?``      everything at once                       ``OK <ON|OFF> <level>
                                                          <deg C> <flags>``
``CLEAR``        clear the reset flag (and the over-      ``OK``
                 temperature flag once cool)
===============  =======================================  ==========================

``LEVEL`` keeps 3 decimals, temperatures are sent with 1.

Error codes: 1 bad checksum, 2 unknown command, 3 bad argument, 4 over
temperature (``ON`` refused).  ``<flags>`` is two hex digits: bit 0 ``RESET``
(the controller has booted since the last ``CLEAR``), bit 1 ``OVERTEMP`` (the
LED reached its limit and was switched off).

A reset is reported twice: the controller sends ``0 BOOT GONIO-LED <version>*CC``
when it has booted (power-up, brown-out, watchdog, or the DTR pulse of opening
the port on an Arduino), and keeps the ``RESET`` flag set in ``STATUS?`` until
the host sends ``CLEAR``.  After a reset the LED is off at level 1.000.

Decisions
---------
* Connecting opens the port exclusively and sends ``ID?``, which must be
  answered with ``GONIO-LED``.  When it is not, the controller is taken to be
  booting (opening the port resets an Uno through DTR): the driver listens,
  sending nothing, for its ``BOOT`` line (up to ``connect_s``) and asks again.
  Then ``CLEAR`` (the power-up reset is expected) and ``OFF``: a known state.
  A port that will not open, or a device that does not identify itself, is
  one :class:`CommError` naming the port.
* Every command waits ``timeout_s`` for the reply with its own sequence
  number.  A line with a bad checksum, another sequence number (a late reply to
  an earlier attempt) or no framing is discarded.  A timeout or a garbled reply
  is retried ``retries`` times with a fresh sequence number; every command is
  idempotent (``ON`` twice is on), so a retry after a lost reply is safe.
* ``set(on, level)`` sends ``LEVEL`` first and then ``ON`` (or just ``OFF``),
  so the LED never shows the old level.  A level outside [0, 1] is a
  ``ValueError`` before anything is sent.
* A reset (a ``BOOT`` line, or the ``RESET`` flag in a status reply) is
  recovered at once: ``CLEAR``, then the last state asked for is re-applied
  and the interrupted command retried.  It is reported as a warning in the log
  and counted in :attr:`SerialLight.stats` (``resets``), so a run can say that
  its light went out.  A reset while recovering from one is a
  :class:`CommError`: the controller is boot-looping.
* A reset is seen only when the host next talks to the controller (a BOOT line
  waits in the input buffer); :meth:`SerialLight.check` asks explicitly.
* ``ERR`` replies are not retried (the controller heard and refused): they
  are a :class:`CommError` with the port, the command and the controller's text.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from dataclasses import dataclass

import serial

from gonio.config import RigConfig, SerialLightConfig, SimLightConfig
from gonio.errors import CommError, ConfigError

__all__ = ["LightStats", "LightStatus", "SerialLight", "checksum", "frame", "parse"]

log = logging.getLogger(__name__)

FIRMWARE_ID = "GONIO-LED"
FLAG_RESET, FLAG_OVERTEMP = 0x01, 0x02
_MAX_SEQ = 9999
_MAX_LINE = 64


def checksum(text: str) -> str:
    """XOR of the bytes of ``text``, as two upper-case hex digits."""
    value = 0
    for byte in text.encode("ascii"):
        value ^= byte
    return f"{value:02X}"


def frame(seq: int, body: str) -> bytes:
    """The line ``<seq> <body>*<CC>\\n``."""
    text = f"{seq} {body}"
    return f"{text}*{checksum(text)}\n".encode("ascii")


def parse(line: bytes) -> tuple[int, str] | None:
    """``(seq, body)`` of a well-framed line with a good checksum, else None."""
    try:
        text = line.decode("ascii").strip()
    except UnicodeDecodeError:
        return None
    body, star, given = text.rpartition("*")
    seq_text, _, rest = body.partition(" ")
    if not star or not seq_text.isdigit() or not rest or given != checksum(body):
        return None
    return int(seq_text), rest


@dataclass(frozen=True)
class LightStatus:
    """What the controller reports of itself.

    Attributes
    ----------
    on:
        Whether the LED is on.
    level:
        Its level, in [0, 1].
    temperature_c:
        Heat-sink temperature, degrees Celsius.
    flags:
        The raw status flags.
    """

    on: bool
    level: float
    temperature_c: float
    flags: int

    @property
    def reset(self) -> bool:
        """The controller has booted since the host last cleared the flag."""
        return bool(self.flags & FLAG_RESET)

    @property
    def overtemp(self) -> bool:
        """The LED reached its temperature limit and was switched off."""
        return bool(self.flags & FLAG_OVERTEMP)


@dataclass(frozen=True)
class LightStats:
    """What went over the wire.

    Attributes
    ----------
    commands:
        Command lines sent (retries included).
    retries:
        Commands repeated after a timeout or a garbled reply.
    discarded:
        Received lines thrown away (bad checksum, wrong sequence number, noise).
    resets:
        Controller resets seen (and recovered).
    """

    commands: int = 0
    retries: int = 0
    discarded: int = 0
    resets: int = 0


class _Reset(Exception):
    """The controller announced a reset while the host waited for a reply."""


class SerialLight:
    """A :class:`gonio.devices.Light` on a serial LED controller.

    Parameters
    ----------
    port:
        Serial port path (``/dev/ttyACM0``, or an emulator's pty).
    baudrate:
        Line speed in bit/s.
    timeout_s:
        Seconds to wait for each reply.
    retries:
        Repeats of a command whose reply timed out or was garbled.
    connect_s:
        Seconds to wait for the controller to identify itself after opening.
    """

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 115200,
        timeout_s: float = 0.2,
        retries: int = 3,
        connect_s: float = 3.0,
    ) -> None:
        self.port_name = port
        self.baudrate = baudrate
        self.timeout_s = timeout_s
        self.retries = retries
        self.firmware = ""
        self._lock = threading.RLock()
        self._seq = 0
        self._want = (False, 1.0)
        self._recovering = False
        self._closed = False
        self._commands = self._retries = self._discarded = self._resets = 0
        self._buffer = bytearray()
        try:
            self._serial = serial.Serial(
                port, baudrate, timeout=0, write_timeout=1.0, exclusive=True
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise CommError(
                f"cannot open light port {port}: {_reason(exc)}; check [light] port in the rig "
                "file, that the controller is plugged in, and that you may use it (dialout group)"
            ) from None
        try:
            self._connect(connect_s)
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_rig(cls, rig: RigConfig, port: str | None = None) -> SerialLight:
        """The light of ``rig``, on its configured port (or ``port``, e.g. an emulator's pty)."""
        light = rig.light
        if isinstance(light, SerialLightConfig):
            return cls(
                port or light.port,
                baudrate=light.baudrate,
                timeout_s=light.timeout_s,
                retries=light.retries,
                connect_s=light.connect_s,
            )
        if isinstance(light, SimLightConfig) and port is not None:
            return cls(port, timeout_s=light.timeout_s, retries=light.retries, connect_s=1.0)
        raise ConfigError(f"{rig.source}: light.port: a simulated light needs its pty")

    # ------------------------------------------------------------------ the Light protocol
    def set(self, on: bool, level: float = 1.0) -> None:
        """Switch the light; ``level`` is the relative output in [0, 1].

        Raises
        ------
        ValueError
            ``level`` outside [0, 1]; nothing is sent.
        CommError
            No good reply after the retries, a refusal, or a boot-looping controller.
        """
        if not (math.isfinite(level) and 0.0 <= level <= 1.0):
            raise ValueError(f"light level must be in [0, 1], got {level}")
        self._check_open()
        with self._lock:
            self._want = (bool(on), float(level))
            self._apply()

    # ------------------------------------------------------------------ extras
    def temperature(self) -> float:
        """The controller's heat-sink temperature, degrees Celsius."""
        reply = self._command("TEMP?")
        try:
            return float(reply)
        except ValueError:
            raise CommError(f"{self.port_name}: light TEMP? answered {reply!r}") from None

    def status(self) -> LightStatus:
        """On/off, level, temperature and flags as the controller reports them.

        A set ``RESET`` flag (a reset whose BOOT line was lost) is recovered
        as a BOOT line is, and the status read again.
        """
        for _ in range(2):
            status = self._status()
            if not status.reset:
                return status
            with self._lock:
                self._recover("the RESET flag in STATUS?")
        return status

    def check(self) -> LightStatus:
        """Ask the controller now (a reset since the last command is found and recovered)."""
        return self.status()

    @property
    def stats(self) -> LightStats:
        """Counts of what went over the wire so far."""
        return LightStats(self._commands, self._retries, self._discarded, self._resets)

    @property
    def resets(self) -> int:
        """Controller resets seen so far."""
        return self._resets

    def close(self) -> None:
        """Close the port (idempotent); the light is left as it is."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(Exception):
            self._serial.close()

    def __enter__(self) -> SerialLight:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals
    def _connect(self, connect_s: float) -> None:
        deadline = time.monotonic() + connect_s
        try:
            reply = self._once("ID?")
        except _Reset:
            reply = None
        else:
            if reply is None:  # booting (opening the port resets an Arduino): let it be
                self._await_boot(deadline)
        while reply is None:
            try:
                reply = self._once("ID?")
            except _Reset:
                continue
            if reply is None and time.monotonic() > deadline:
                raise CommError(
                    f"{self.port_name}: no light controller answered ID? within {connect_s:g} s "
                    f"at {self.baudrate} bit/s; check the port, the baud rate and that the "
                    "controller runs drivers/firmware/led_controller.ino"
                )
        if not reply.startswith(FIRMWARE_ID):
            raise CommError(
                f"{self.port_name}: the device answered ID? with {reply!r}, not {FIRMWARE_ID}: "
                "this is not a gonio light controller"
            )
        self.firmware = reply
        self._command("CLEAR")  # the power-up (or port-open) reset is expected
        self._want = (False, 1.0)
        self._apply()

    def _await_boot(self, deadline: float) -> bool:
        """Listen, sending nothing (a bootloader must not be fed lines), for a BOOT line."""
        while (line := self._readline(deadline)) is not None:
            parsed = parse(line)
            if parsed is not None and parsed[0] == 0 and parsed[1].startswith("BOOT"):
                return True
            self._discarded += 1
        return False

    def _apply(self) -> None:
        on, level = self._want
        if on:
            self._command(f"LEVEL {level:.3f}")
            self._command("ON")
        else:
            self._command("OFF")

    def _status(self) -> LightStatus:
        reply = self._command("STATUS?")
        parts = reply.split()
        try:
            state, level, temp, flags = parts
            if state not in ("ON", "OFF"):
                raise ValueError(state)
            return LightStatus(state == "ON", float(level), float(temp), int(flags, 16))
        except ValueError:
            raise CommError(f"{self.port_name}: light STATUS? answered {reply!r}") from None

    def _recover(self, why: str) -> None:
        """A reset happened: clear the flag, re-apply the last state asked for."""
        if self._recovering:
            raise CommError(
                f"{self.port_name}: the light controller reset again while recovering from a "
                "reset; check its power supply"
            )
        self._resets += 1
        on, level = self._want
        state = f"on at level {level:.3f}" if on else "off"
        log.warning(
            "%s: the light controller reset (%s); re-applying: %s", self.port_name, why, state
        )
        self._recovering = True
        try:
            self._command("CLEAR")
            self._apply()
        finally:
            self._recovering = False

    def _command(self, body: str) -> str:
        """Send ``body``; the text after ``OK`` of its reply (retrying, recovering resets)."""
        self._check_open()
        attempts = self.retries + 1
        with self._lock:
            for attempt in range(attempts):
                if attempt:
                    self._retries += 1
                try:
                    reply = self._once(body)
                except _Reset:
                    self._recover("BOOT line")
                    continue
                if reply is not None:
                    return reply
        tries = f" after {attempts} attempts" if attempts > 1 else ""
        raise CommError(
            f"{self.port_name}: light command {body!r} got no valid reply within "
            f"{self.timeout_s:g} s{tries}; check the cable, power and baud rate {self.baudrate}"
        )

    def _once(self, body: str) -> str | None:
        """One attempt: the reply's text after ``OK``, or None on a timeout or garbled reply.

        Raises
        ------
        _Reset
            A BOOT line arrived.
        CommError
            The controller answered ``ERR``.
        """
        self._seq = self._seq % _MAX_SEQ + 1
        seq = self._seq
        try:
            self._serial.write(frame(seq, body))
            self._serial.flush()
        except (serial.SerialException, OSError) as exc:
            raise CommError(
                f"{self.port_name}: cannot write to the light controller: {_reason(exc)}"
            ) from None
        self._commands += 1
        deadline = time.monotonic() + self.timeout_s
        while True:
            line = self._readline(deadline)
            if line is None:
                return None
            parsed = parse(line)
            if parsed is None:
                self._discarded += 1
                if seq_of(line) == seq:
                    return None  # our reply, garbled: retry now rather than time out
                continue
            got, text = parsed
            if got == 0 and text.startswith("BOOT"):
                raise _Reset(text)
            if got != seq:
                self._discarded += 1  # a late reply to an earlier attempt
                continue
            if text == "OK" or text.startswith("OK "):
                return text[3:]
            if text.startswith("ERR"):
                raise CommError(f"{self.port_name}: the light controller refused {body!r}: {text}")
            self._discarded += 1
            return None

    def _readline(self, deadline: float) -> bytes | None:
        """The next line received before ``deadline`` (monotonic seconds), or None."""
        while b"\n" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            try:
                self._serial.timeout = left
                chunk = self._serial.read(max(1, self._serial.in_waiting))
            except (serial.SerialException, OSError) as exc:
                raise CommError(
                    f"{self.port_name}: cannot read from the light controller: {_reason(exc)}"
                ) from None
            self._buffer += chunk
            if b"\n" not in self._buffer and len(self._buffer) > 4 * _MAX_LINE:
                self._buffer.clear()  # line noise with no end
                self._discarded += 1
        line, _, rest = bytes(self._buffer).partition(b"\n")
        self._buffer = bytearray(rest)
        return line

    def _check_open(self) -> None:
        if self._closed:
            raise CommError(f"{self.port_name}: the light controller port is closed")


def seq_of(line: bytes) -> int | None:
    """The sequence number a line starts with, checksum or not (None if it has none)."""
    head = line.split(b" ", 1)[0]
    return int(head) if head.isdigit() and len(head) <= 4 else None


def _reason(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
