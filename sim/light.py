"""The simulated light: an LED controller emulated on a pseudo-terminal.

:class:`LightControllerEmulator` opens a pty and serves it from one thread,
speaking the gonio light-controller line protocol (documented in
:mod:`drivers.serial_light` and ``drivers/firmware/README.md``) as the
reference firmware ``drivers/firmware/led_controller.ino`` does.  The real
driver, :class:`drivers.serial_light.SerialLight`, opens
:attr:`LightControllerEmulator.port` as it would open ``/dev/ttyACM0``, so every
simulated run exercises it.  The simulated camera reads
:attr:`LightControllerEmulator.output` in-process when it renders: the light's
*true* output, not what the driver believes it set (as it reads the servo
emulator's true joint angles).

:class:`SimLight` is the old in-process light (no wire), kept for tests of the
camera and the scene that need a light and no pty.

What it models, and what it decided
-----------------------------------
* Framing of the protocol: ``<seq> <body>*<CC>\\n`` where ``CC`` is the XOR of
  the bytes before ``*`` in two upper-case hex digits.  The framing is written
  here again rather than imported from the driver (``sim/`` never imports
  ``drivers/``): the emulator is a second, independent implementation, as the
  firmware is a third.
* State: on/off, level in [0, 1] (kept to 3 decimals, as the firmware keeps
  its PWM duty), status flags (bit 0 ``RESET``: set at power-up and at every
  reset until the host sends ``CLEAR``; bit 1 ``OVERTEMP``: latched when the
  LED reaches ``overtemp_c``, which also switches it off; ``CLEAR`` clears both
  once the LED is below the limit).  After a reset the light is off at level 1.0.
* Temperature: a first-order heat sink, ``dT/dt = (ambient + rise * output - T) / tau``
  in emulator time (``time_scale`` emulator seconds per wall-clock second), so
  it rises with the level and falls when the light is off.
* Faults (:mod:`sim.faults`, device 0): ``drop`` (no reply), ``corrupt`` (one
  character of the reply changed, so its checksum fails), ``garbage`` (random
  printable bytes and a newline before the reply), ``delay`` (the reply sent
  ``delay_s`` wall-clock seconds late), ``reset`` (at a command, before it is
  executed: the controller reboots, the command is lost, the light goes off,
  and after ``boot_s`` emulator seconds it announces ``0 BOOT ...``; bytes
  that arrive while it boots are lost, as a bootloader loses them).
  :meth:`LightControllerEmulator.reset` resets it between commands (a brown-out).
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import threading
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass

from sim.faults import Fault, FaultInjector
from sim.pty_device import PtyDevice

__all__ = ["FIRMWARE", "LightControllerEmulator", "LightState", "SimLight", "checksum", "frame"]

#: What the controller answers ``ID?`` with and announces at boot.
FIRMWARE = "GONIO-LED 1.0"
FLAG_RESET, FLAG_OVERTEMP = 0x01, 0x02
ERR_CHECKSUM, ERR_UNKNOWN, ERR_ARGUMENT, ERR_OVERTEMP = 1, 2, 3, 4
_MAX_LINE = 64


def checksum(text: str) -> str:
    """The protocol's checksum of ``text``: XOR of its bytes, two upper-case hex digits."""
    value = 0
    for byte in text.encode("ascii", "replace"):
        value ^= byte
    return f"{value:02X}"


def frame(seq: int, body: str) -> bytes:
    """One protocol line: ``<seq> <body>*<CC>\\n``."""
    text = f"{seq} {body}"
    return f"{text}*{checksum(text)}\n".encode("ascii")


@dataclass(frozen=True)
class LightState:
    """The controller's true state, read in-process (for the camera and tests).

    Attributes
    ----------
    on:
        Whether the LED is switched on.
    level:
        The level it is set to, in [0, 1].
    output:
        The light's true output in [0, 1]: ``level`` when on, else 0.
    temperature_c:
        The LED's heat-sink temperature, degrees Celsius.
    flags:
        The status flags (bit 0 reset, bit 1 over-temperature).
    booting:
        Whether it is rebooting (deaf, dark).
    resets:
        How many times it has reset since the emulator started.
    """

    on: bool
    level: float
    output: float
    temperature_c: float
    flags: int
    booting: bool
    resets: int


class LightControllerEmulator(PtyDevice):
    """An LED controller answering the gonio light protocol on a pseudo-terminal.

    Parameters
    ----------
    faults:
        Faults to inject (:class:`sim.faults.Fault` list or a ready injector);
        the light is device 0.
    time_scale:
        Emulator seconds per wall-clock second (temperature, boot time).
    ambient_c:
        Temperature of the heat sink with the light off, degrees Celsius.
    rise_c:
        Steady-state temperature rise at full output, kelvin.
    tau_s:
        Thermal time constant of the heat sink, emulator seconds.
    overtemp_c:
        Temperature at which the controller switches the LED off, degrees Celsius.
    boot_s:
        Emulator seconds a reset takes before the ``BOOT`` line.
    seed:
        Seeds the fault injector for a fault list.
    """

    def __init__(
        self,
        faults: Iterable[Fault] | FaultInjector | None = None,
        *,
        time_scale: float = 1.0,
        ambient_c: float = 25.0,
        rise_c: float = 30.0,
        tau_s: float = 60.0,
        overtemp_c: float = 80.0,
        boot_s: float = 0.05,
        seed: int = 0,
    ) -> None:
        if not (time_scale > 0 and math.isfinite(time_scale)):
            raise ValueError(f"time_scale must be a finite number > 0, got {time_scale}")
        if not tau_s > 0:
            raise ValueError(f"tau_s must be > 0, got {tau_s}")
        self.faults = (
            faults if isinstance(faults, FaultInjector) else FaultInjector(faults or (), seed)
        )
        self.time_scale = time_scale
        self.ambient_c = ambient_c
        self.rise_c = rise_c
        self.tau_s = tau_s
        self.overtemp_c = overtemp_c
        self.boot_s = boot_s
        #: Commands received (by their first word), malformed lines under ``"?"``.
        self.commands: Counter[str] = Counter()
        self._wall0 = time.monotonic()
        self._lock = threading.RLock()
        self._on = False
        self._level = 1.0
        self._temp = ambient_c
        self._t = 0.0
        self._flags = FLAG_RESET  # it has just been powered up
        self._booting = False
        self._resets = 0
        self._reset_requested = threading.Event()
        self._buffer = bytearray()
        self._start("light-emulator")

    # ------------------------------------------------------------ public
    def now(self) -> float:
        """Emulator time in seconds."""
        return (time.monotonic() - self._wall0) * self.time_scale

    @property
    def output(self) -> float:
        """The light's true output in [0, 1] (what the camera sees now)."""
        return self.state().output

    def state(self) -> LightState:
        """The controller's true state now."""
        with self._lock:
            self._advance()
            output = self._level if self._on and not self._booting else 0.0
            return LightState(
                self._on,
                self._level,
                output,
                self._temp,
                self._flags,
                self._booting,
                self._resets,
            )

    def reset(self) -> None:
        """Reset the controller now, between commands (a brown-out or a watchdog)."""
        self._reset_requested.set()

    def inject(self, fault: Fault) -> None:
        """Arm one more fault from now on."""
        self.faults.add(fault)

    # ------------------------------------------------------------ model
    def _advance(self) -> None:
        """Bring the temperature (and the over-temperature cut-out) up to now."""
        now = self.now()
        dt = now - self._t
        self._t = now
        if dt <= 0:
            return
        output = self._level if self._on and not self._booting else 0.0
        target = self.ambient_c + self.rise_c * output
        self._temp = target + (self._temp - target) * math.exp(-dt / self.tau_s)
        if self._temp >= self.overtemp_c and self._on:
            self._on = False
            self._flags |= FLAG_OVERTEMP

    def _reboot(self) -> None:
        """Power-cycle: dark and deaf for ``boot_s``, then RAM defaults and a BOOT line."""
        with self._lock:
            self._advance()
            self._booting = True
            self._on = False
            self._resets += 1
        time.sleep(self.boot_s / self.time_scale)
        with contextlib.suppress(OSError):  # a bootloader loses what arrives meanwhile
            while os.read(self._master, 4096):
                pass
        with self._lock:
            self._advance()
            self._booting = False
            self._level = 1.0
            self._flags |= FLAG_RESET
            self._buffer.clear()
        self._write(frame(0, f"BOOT {FIRMWARE}"))

    # ------------------------------------------------------------ serving
    def _serve(self) -> None:
        while not self._stop.is_set():
            if self._reset_requested.is_set():
                self._reset_requested.clear()
                self._reboot()
            try:
                ready, _, _ = select.select([self._master], [], [], 0.005)
            except (OSError, ValueError):
                return
            if not ready:
                continue
            try:
                data = os.read(self._master, 4096)
            except BlockingIOError:
                continue
            except OSError:
                time.sleep(0.005)
                continue
            self._buffer += data
            while b"\n" in self._buffer:
                line, _, rest = bytes(self._buffer).partition(b"\n")
                self._buffer = bytearray(rest)
                self._line(line.rstrip(b"\r"))
                if self._stop.is_set():
                    return
            if len(self._buffer) > _MAX_LINE:  # no newline in sight: line noise
                self._buffer.clear()

    def _line(self, raw: bytes) -> None:
        text = raw.decode("ascii", "replace").strip()
        if not text:
            return
        body, star, given = text.rpartition("*")
        seq_text, _, command = body.partition(" ")
        if not star or not seq_text.isdigit() or not command:
            self.commands["?"] += 1
            return  # not a line of the protocol: no sequence number to answer with
        seq = int(seq_text)
        self.commands[command.split()[0]] += 1
        if self.faults.fire("reset", 0):
            self._reboot()
            return
        if given.upper() != checksum(body):
            self._reply(seq, f"ERR {ERR_CHECKSUM} bad checksum")
            return
        self._reply(seq, self._execute(command))

    def _execute(self, command: str) -> str:
        word, *args = command.split()
        with self._lock:
            self._advance()
            if word in ("ID?", "ON", "OFF", "TEMP?", "STATUS?", "CLEAR") and args:
                return f"ERR {ERR_ARGUMENT} {word} takes no argument"
            if word == "ID?":
                return f"OK {FIRMWARE}"
            if word == "ON":
                if self._flags & FLAG_OVERTEMP:
                    return f"ERR {ERR_OVERTEMP} over temperature; send CLEAR when cool"
                self._on = True
                return "OK"
            if word == "OFF":
                self._on = False
                return "OK"
            if word == "LEVEL":
                try:
                    level = float(args[0]) if len(args) == 1 else math.nan
                except ValueError:
                    level = math.nan
                if not 0.0 <= level <= 1.0:
                    return f"ERR {ERR_ARGUMENT} LEVEL takes one number in [0, 1]"
                self._level = round(level, 3)
                return "OK"
            if word == "TEMP?":
                return f"OK {self._temp:.1f}"
            if word == "STATUS?":
                state = "ON" if self._on else "OFF"
                return f"OK {state} {self._level:.3f} {self._temp:.1f} {self._flags:02X}"
            if word == "CLEAR":
                self._flags &= ~FLAG_RESET
                if self._temp < self.overtemp_c:
                    self._flags &= ~FLAG_OVERTEMP
                return "OK"
        return f"ERR {ERR_UNKNOWN} unknown command {word[:16]}"

    def _reply(self, seq: int, body: str) -> None:
        if self.faults.fire("drop", 0):
            return
        data = frame(seq, body)
        if self.faults.fire("corrupt", 0):
            k = len(str(seq)) + 2  # a character of the body, after "<seq> "
            k = min(k, len(data) - 5)
            data = data[:k] + bytes([data[k] ^ 0x01]) + data[k + 1 :]
        if self.faults.fire("garbage", 0):
            junk = self.faults.garbage()
            data = bytes(33 + b % 94 for b in junk) + b"\n" + data
        late = self.faults.fire("delay", 0)
        if late:
            time.sleep(late.delay_s)
        self._write(data)

    def _write(self, data: bytes) -> None:
        with contextlib.suppress(BlockingIOError, OSError):  # nobody listening
            os.write(self._master, data)


class SimLight:
    """An in-process light with no wire: on or off, at a level in [0, 1].

    For tests of the camera and the scene; the simulated rig uses
    :class:`LightControllerEmulator` behind the real driver.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._on = False
        self._level = 1.0
        #: How many times it was switched (for tests and the run log).
        self.switches = 0

    def set(self, on: bool, level: float = 1.0) -> None:
        """Switch the light; ``level`` is its output relative to full, in [0, 1]."""
        if not (math.isfinite(level) and 0.0 <= level <= 1.0):
            raise ValueError(f"light level must be in [0, 1], got {level}")
        with self._lock:
            if bool(on) != self._on:
                self.switches += 1
            self._on = bool(on)
            self._level = float(level)

    @property
    def output(self) -> float:
        """The output the camera sees now: 0 when off, else the level."""
        with self._lock:
            return self._level if self._on else 0.0
