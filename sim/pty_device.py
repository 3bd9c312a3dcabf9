"""A simulated device at the far end of a pseudo-terminal, served from one thread.

The servo emulator and the light-controller emulator both open a pty, put its
slave end in raw mode (a client's pyserial opens that path as it would a USB
adapter), keep the master end non-blocking (a reply nobody reads must not
block the serving thread), and serve it until :meth:`PtyDevice.close`.  This
base class holds that part once; a subclass implements ``_serve``, which reads
``self._master`` until ``self._stop`` is set.
"""

from __future__ import annotations

import contextlib
import os
import pty
import threading
import tty
from typing import Self

__all__ = ["PtyDevice"]


class PtyDevice:
    """Open a pty and serve it from a daemon thread; a context manager."""

    port: str

    def _start(self, name: str) -> None:
        """Open the pty and start the thread ``name`` running ``self._serve``."""
        self._master, self._slave = pty.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=name, daemon=True)
        self._thread.start()

    def _serve(self) -> None:  # pragma: no cover - every device serves its own protocol
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop serving and close the pty (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
