"""Fault injection for the simulated rig: seeded, reproducible, declared as data.

A :class:`Fault` says what goes wrong, to which device, how often and from
when; a :class:`FaultInjector` holds a list of them with one seeded random
generator, so a run with the same faults and seed fails the same way every
time.  The servo emulator asks the injector at each reply and each move; later
simulated devices (the camera) ask it with their own kinds.

Kinds the servo emulator understands
------------------------------------
``drop``
    The status packet is not sent (the driver sees a timeout).
``corrupt``
    The status packet is sent with its CRC inverted.
``garbage``
    Random bytes go on the line before the status packet.
``delay``
    The status packet is sent ``delay_s`` late (wall-clock seconds); the
    replies queued behind it on the chain wait too.
``lost_instruction``
    The servo reads the instruction as corrupt: it answers a unicast
    instruction with a CRC-error status and ignores a broadcast one (a lost
    SYNC_WRITE).
``hardware``
    At a move (a new goal position), the servo raises Hardware Error Status
    ``bit`` (default overload): the alert bit is set in every status packet
    and, where the bit is in the Shutdown register, torque drops.  Only
    REBOOT clears it.
``silent``
    From then on the servo answers nothing at all (a dead servo or a broken cable).
``replace``
    The status packet is replaced by ``payload`` (any bytes: for testing how a
    client copes with what a faulty device might send).

Kinds the simulated camera understands (device 0): ``no_file`` (the shutter
fires but no file arrives) and ``corrupt_file`` (the file is cut short).

Kinds the light-controller emulator understands (device 0, see :mod:`sim.light`):
``drop``, ``corrupt`` (one character of the reply line changed), ``garbage``
(a line of noise before the reply), ``delay``, and ``reset`` (at a command,
before it runs: the controller reboots, the light goes off, the command is
lost and a ``BOOT`` line follows).

Counting: each fault sees the events of its kind for its servo (``servo=None``
means any servo), lets the first ``after`` pass, then fires with
``probability`` on each, at most ``count`` times (``None``: no limit).
"""

from __future__ import annotations

import random
import threading
from collections.abc import Iterable
from dataclasses import dataclass, field

__all__ = ["FAULT_KINDS", "Fault", "FaultInjector"]

FAULT_KINDS = (
    "drop",
    "corrupt",
    "garbage",
    "delay",
    "lost_instruction",
    "hardware",
    "silent",
    "replace",
    "no_file",
    "corrupt_file",
    "reset",
)


@dataclass(frozen=True)
class Fault:
    """One kind of failure, where and how often it happens.

    Attributes
    ----------
    kind:
        One of :data:`FAULT_KINDS` (or a kind another simulated device defines).
    servo:
        The device ID it applies to; ``None`` for every device.
    probability:
        Chance of firing at each eligible event, in [0, 1].
    after:
        Eligible events to let pass before the fault can fire.
    count:
        Most times it fires; ``None`` for no limit.
    bit:
        For ``hardware``: the Hardware Error Status bit (0x20 overload,
        0x04 overheating, 0x01 input voltage).
    delay_s:
        For ``delay``: how late the reply is, in wall-clock seconds.
    payload:
        For ``replace``: the bytes sent instead of the reply.
    """

    kind: str
    servo: int | None = None
    probability: float = 1.0
    after: int = 0
    count: int | None = 1
    bit: int = 0x20
    delay_s: float = 0.2
    payload: bytes = b""

    def __post_init__(self) -> None:
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"fault probability must be in [0, 1], got {self.probability}")
        if self.after < 0 or (self.count is not None and self.count < 0):
            raise ValueError("fault 'after' and 'count' must be >= 0")
        if self.delay_s < 0:
            raise ValueError(f"fault delay_s must be >= 0, got {self.delay_s}")


@dataclass
class _Armed:
    fault: Fault
    seen: int = 0
    fired: int = 0


@dataclass
class FaultInjector:
    """Decides, reproducibly, when each declared fault happens.

    Parameters
    ----------
    faults:
        The faults to inject.
    seed:
        Seeds the generator behind probabilities and garbage bytes.
    """

    faults: Iterable[Fault] = ()
    seed: int = 0
    _armed: list[_Armed] = field(init=False, repr=False)
    _rng: random.Random = field(init=False, repr=False)
    _lock: threading.Lock = field(init=False, repr=False, default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self._armed = [_Armed(f) for f in self.faults]
        self._rng = random.Random(self.seed)

    def add(self, fault: Fault) -> None:
        """Arm one more fault (from now on)."""
        with self._lock:
            self._armed.append(_Armed(fault))

    def fire(self, kind: str, device: int) -> Fault | None:
        """Count one ``kind`` event on ``device``; the fault that fires, if any."""
        hit: Fault | None = None
        with self._lock:
            for armed in self._armed:
                fault = armed.fault
                if fault.kind != kind or (fault.servo is not None and fault.servo != device):
                    continue
                armed.seen += 1
                if armed.seen <= fault.after:
                    continue
                if fault.count is not None and armed.fired >= fault.count:
                    continue
                if fault.probability < 1.0 and self._rng.random() >= fault.probability:
                    continue
                armed.fired += 1
                hit = hit or fault
        return hit

    def fired(self, kind: str | None = None) -> int:
        """How many times faults (of ``kind``, or all) have fired so far."""
        with self._lock:
            return sum(a.fired for a in self._armed if kind is None or a.fault.kind == kind)

    def garbage(self, n_max: int = 12) -> bytes:
        """A few random bytes that never contain a packet header."""
        with self._lock:
            n = self._rng.randint(1, n_max)
            return bytes(self._rng.choice(range(0, 0xFD)) for _ in range(n))
