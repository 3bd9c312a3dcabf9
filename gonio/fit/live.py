"""``LiveFitter``: refit while an acquisition runs, and say when more data buys nothing.

An acquisition consumer (``on_start(info)``, ``on_samples(samples)``,
``on_stop(status)``, like the progress display): it keeps every sample it is
given and, every ``every_samples`` new samples or ``every_s`` seconds, hands
all of them to a worker thread that refits with a warm start. The current
parameters and uncertainties are published as a thread-safe
:class:`LiveSnapshot`; :attr:`LiveFitter.converged` says when the fit has
settled, so a run can stop early and save shutter actuations
(``gonio acquire --stop-when-converged`` polls it after each pose).

Decisions
---------
* The acquisition loop never waits for a fit. Requests go through a bounded
  queue (``queue_size``, default 1) that holds the samples to fit; when it is
  full, the waiting request is replaced by the newer one. Each request holds
  *all* samples so far, so a replaced request loses nothing but a stale fit.
* The "every T seconds" clock is read when samples arrive; with no new samples
  there is nothing to refit, so no timer thread is needed.
* The first fit searches from ``starts`` starting points (:func:`gonio.fit.fit`);
  later ones start from the previous parameters only (``starts=1``), which is
  what a warm start means here. A refit waits until there are at least as
  many samples as the model needs.
* Converged means: for ``patience`` consecutive refits (default 2), every free
  scalar moved by at most ``stable`` relative to max(|p|, ``atol``) since the
  previous refit, and its one-sigma uncertainty is at most ``target`` relative
  to max(|p|, ``atol``). A later refit that breaks either clears the flag.
* An exception in the worker stops further refits and is re-raised by
  ``on_stop`` (with a note saying where it came from); the snapshot's
  ``error`` shows it meanwhile. ``on_stop`` runs one final fit on every sample
  (unless ``final_fit=False`` or nothing is new), then ends the worker and
  joins it: no thread outlives the run.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from gonio.brdf.base import Model
from gonio.errors import DataError
from gonio.fit.driver import DEFAULT_ALGORITHM
from gonio.fit.fitter import FitResult, fit, resolve_objective
from gonio.fit.transforms import Layout
from gonio.samples import BRDFSamples, concat

__all__ = ["LiveFitter", "LiveSnapshot"]

_STOP = object()


@dataclass(frozen=True)
class LiveSnapshot:
    """What the live fit knows now.

    Attributes
    ----------
    params, uncertainty:
        The latest fit's (empty before the first fit).
    n_received:
        Samples received so far.
    n_fitted:
        Samples in the latest fit.
    refits:
        Fits completed.
    converged:
        See the module docstring.
    result:
        The latest :class:`~gonio.fit.FitResult`, or None.
    error:
        The worker's exception as one line, or None.
    """

    params: Mapping[str, Any]
    uncertainty: Mapping[str, Any]
    n_received: int
    n_fitted: int
    refits: int
    converged: bool
    result: FitResult | None
    error: str | None


class LiveFitter:
    """Refits ``model`` in a worker thread as samples arrive.

    Parameters
    ----------
    model:
        The model to fit.
    every_samples:
        Refit after this many new samples.
    every_s:
        ... or when this many seconds have passed since the last request and
        there are new samples.
    target:
        Converged needs every uncertainty <= target * max(|p|, atol).
    stable:
        Converged needs every change between refits <= stable * max(|p|, atol).
    patience:
        Consecutive refits that must meet both.
    atol:
        Floor of the scale |p| in both tests (parameters near 0).
    queue_size:
        Pending requests the queue holds.
    final_fit:
        Fit once more on every sample at ``on_stop``.
    objective, algorithm, starts, start, fixed:
        As for :func:`gonio.fit.fit` (the objective is resolved on the first
        samples and then kept).
    **fit_options:
        Other keywords for :func:`gonio.fit.fit` (``subsample``, ``maxtime``, ...).
    """

    def __init__(
        self,
        model: Model,
        *,
        every_samples: int = 500,
        every_s: float = 5.0,
        target: float = 0.01,
        stable: float = 1e-3,
        patience: int = 2,
        atol: float = 1e-3,
        queue_size: int = 1,
        final_fit: bool = True,
        objective: str = "auto",
        algorithm: str = DEFAULT_ALGORITHM,
        starts: int = 3,
        start: Mapping[str, Any] | None = None,
        fixed: Mapping[str, Any] | None = None,
        **fit_options: Any,
    ) -> None:
        if every_samples < 1 or every_s <= 0 or patience < 1 or queue_size < 1:
            raise ValueError(
                "LiveFitter: every_samples, patience and queue_size must be >= 1, every_s > 0"
            )
        self.model = model
        self.every_samples = int(every_samples)
        self.every_s = float(every_s)
        self.target = float(target)
        self.stable = float(stable)
        self.patience = int(patience)
        self.atol = float(atol)
        self.queue_size = int(queue_size)
        self.final_fit = final_fit
        self._objective_option = objective
        self._fit = {"algorithm": algorithm, "fixed": fixed, **fit_options}
        self._starts = int(starts)
        self._start = dict(start) if start else None
        self.info: Any = None
        self._lock = threading.Lock()
        self._idle = threading.Condition(self._lock)
        self._thread: threading.Thread | None = None
        self._reset()

    # ------------------------------------------------------------------ state
    def _reset(self) -> None:
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=self.queue_size)
        self._pending: list[BRDFSamples] = []
        self._merged: BRDFSamples | None = None
        self._received = 0
        self._new = 0
        self._last_request = time.monotonic()
        self._needed: int | None = None
        self._channels: tuple[str, ...] | None = None
        self._objective: str | None = None
        self._requested = 0
        self._done = 0
        self._result: FitResult | None = None
        self._previous: FitResult | None = None
        self._streak = 0
        self._converged = False
        self._error: BaseException | None = None
        self._refits = 0

    def snapshot(self) -> LiveSnapshot:
        """The current parameters, uncertainties and status (a consistent copy)."""
        with self._lock:
            r = self._result
            return LiveSnapshot(
                params=dict(r.params) if r else {},
                uncertainty=dict(r.uncertainty) if r else {},
                n_received=self._received,
                n_fitted=r.n_samples if r else 0,
                refits=self._refits,
                converged=self._converged,
                result=r,
                error=None
                if self._error is None
                else f"{type(self._error).__name__}: {self._error}",
            )

    @property
    def result(self) -> FitResult | None:
        """The latest fit, or None."""
        with self._lock:
            return self._result

    @property
    def converged(self) -> bool:
        """True when the fit has settled (see the module docstring)."""
        with self._lock:
            return self._converged

    def should_stop(self) -> bool:
        """For ``--stop-when-converged``: the same as :attr:`converged`."""
        return self.converged

    def wait(self, timeout: float | None = None) -> bool:
        """Block until every refit requested so far has finished; False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._idle:
            while self._done < self._requested:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._idle.wait(left)
            return True

    # ------------------------------------------------------------------ consumer interface
    def on_start(self, info: Any = None) -> None:
        """A run begins: forget any earlier run's samples and start the worker."""
        if self._thread is not None:
            self._shutdown()
        with self._lock:
            self._reset()
            self.info = info
        self._thread = threading.Thread(target=self._work, name="gonio-live-fit", daemon=True)
        self._thread.start()

    def on_samples(self, samples: BRDFSamples) -> None:
        """New samples from one pose; may request a refit (never waits for one)."""
        if self._thread is None:
            self.on_start(None)
        if not isinstance(samples, BRDFSamples):
            raise TypeError(f"on_samples: expected BRDFSamples, got {type(samples).__name__}")
        if self._channels is None:
            layout = Layout(self.model, samples.channels, self._start, self._fit["fixed"])
            self._needed = layout.n_per_channel + 1
            self._objective = resolve_objective(self._objective_option, samples)
            self._channels = samples.channels
        elif samples.channels != self._channels:
            raise DataError(
                f"on_samples: these samples have channels {samples.channels!r}; the run's "
                f"first samples had {self._channels!r}, and every batch must match them"
            )
        with self._lock:
            self._pending.append(samples)
            self._received += len(samples)
            self._new += len(samples)
            now = time.monotonic()
            due = self._new >= self.every_samples or (
                self._new > 0 and now - self._last_request >= self.every_s
            )
            due = due and self._received >= self._needed and self._error is None
        if due:
            self._request(block=False)

    def on_stop(self, status: Any = None) -> None:
        """The run ended: a final fit, then the worker stops; re-raises a worker error.

        The last fit is then :attr:`result` (None if there were never enough samples).
        """
        if self._thread is None:
            return
        with self._lock:
            final = (
                self.final_fit
                and self._error is None
                and self._new > 0
                and self._needed is not None
                and self._received >= self._needed
            )
        if final:
            self._request(block=True)
        self._shutdown()
        if self._error is not None:
            error = self._error
            error.add_note("raised in the LiveFitter's worker thread")
            raise error

    # ------------------------------------------------------------------ internals
    def _request(self, block: bool) -> None:
        with self._lock:
            parts = ([self._merged] if self._merged is not None else []) + self._pending
            self._merged = concat(parts) if len(parts) > 1 else parts[0]
            self._pending = []
            self._new = 0
            self._last_request = time.monotonic()
            self._requested += 1
        item = self._merged
        if block:
            self._queue.put(item)
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            try:
                self._queue.get_nowait()  # drop the stale request: this one holds its samples too
                with self._lock:
                    self._done += 1
                    self._idle.notify_all()
            except queue.Empty:
                pass
            self._queue.put_nowait(item)

    def _shutdown(self) -> None:
        thread = self._thread
        if thread is None:
            return
        self._queue.put(_STOP)
        thread.join()
        self._thread = None

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            try:
                with self._lock:
                    skip = self._error is not None
                    warm = self._result
                if not skip:
                    result = self._refit(item, warm)
                    self._publish(result)
            except BaseException as exc:
                with self._lock:
                    self._error = exc
            finally:
                with self._lock:
                    self._done += 1
                    self._idle.notify_all()

    def _refit(self, samples: BRDFSamples, warm: FitResult | None) -> FitResult:
        options = dict(self._fit)
        if warm is not None:
            free = {k: v for k, v in warm.params.items() if k not in (options["fixed"] or {})}
            return fit(
                samples, self.model, objective=self._objective, starts=1, start=free, **options
            )
        return fit(
            samples,
            self.model,
            objective=self._objective,
            starts=self._starts,
            start=self._start,
            **options,
        )

    def _settled(self, new: FitResult, old: FitResult | None) -> bool:
        if old is None:
            return False
        for name, value in new.params.items():
            v = np.atleast_1d(np.asarray(value, dtype=np.float64))
            prev = np.atleast_1d(np.asarray(old.params[name], dtype=np.float64))
            sd = np.atleast_1d(np.asarray(new.uncertainty[name], dtype=np.float64))
            scale = np.maximum(np.abs(v), self.atol)
            if not np.all(np.abs(v - prev) <= self.stable * scale):
                return False
            if not np.all(sd <= self.target * scale) or not np.all(np.isfinite(sd)):
                return False
        return True

    def _publish(self, result: FitResult) -> None:
        with self._lock:
            settled = self._settled(result, self._result)
            self._streak = self._streak + 1 if settled else 0
            self._converged = self._streak >= self.patience
            self._previous = self._result
            self._result = result
            self._refits += 1
