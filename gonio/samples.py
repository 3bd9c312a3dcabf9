"""BRDFSamples: the one currency between stages, and its interchange CSV.

Every stage after radiometry (store, fitter, exporters, reports) speaks
:class:`BRDFSamples`: a frozen struct of arrays holding, for N samples and C
channels, the incident and outgoing unit vectors in the sample frame, the BRDF
value in 1/sr, an optional one-sigma uncertainty, the index of the pose that
produced each sample, and the channel names.  This module also reads and writes
the sample interchange CSV, a public contract (DESIGN.md, "Public contracts")::

    theta_i,phi_i,theta_o,phi_o,f_r,f_g,f_b,sigma_r,sigma_g,sigma_b,pose

Angles in that file are in degrees and values in 1/sr; everywhere else angles
are radians.

Decisions
---------
* Validation happens once, in ``__post_init__``: arrays are converted to
  float64 (``pose`` to int64), copied and made read-only, so a
  :class:`BRDFSamples` that exists is consistent, finite and immutable.  Shape
  ``(N,)`` for ``value``/``sigma`` means one channel.  Unit vectors must have
  length 1 within 1e-6 and are kept as given (not renormalised).
* Negative BRDF values are allowed: a noisy measurement of a dark sample dips
  below zero, and clipping it would bias every fit.  ``sigma`` must be >= 0;
  ``sigma=None`` means "unknown", which is not the same as zero.
* ``pose`` indices are non-negative integers; :func:`concat` keeps them as they
  are (the caller owns the numbering of poses).
* Channel names are non-empty, unique, and free of commas, quotes, ``#`` and
  whitespace, so every name is a valid CSV column suffix.  Defaults (see
  :func:`default_channels`): ``("f",)`` for one channel, ``("r", "g", "b")`` for
  three, ``("c0", "c1", ...)`` otherwise.
* Angles come from :mod:`gonio.geometry`: theta in [0, pi] (stable at the
  poles) and phi in [0, 2 pi), never -0.0, 0 at a pole.
  :meth:`BRDFSamples.from_angles` accepts any finite angles;
  :meth:`BRDFSamples.angles` returns these canonical ones.
* CSV columns: a single channel named ``"f"`` is written ``f`` / ``sigma``;
  any other channel ``c`` is ``f_c`` / ``sigma_c``.  The ``pose`` column is
  always written and is optional on reading (default 0).  Values are written
  with ``repr`` (shortest string that round-trips), so values and
  uncertainties survive a write/read exactly; directions go through degrees and
  come back to within a few ulp.
* Writing goes to a temporary file in the target's directory, fsynced, then
  ``os.replace``-d over the target: a failed write leaves neither a partial
  file nor a damaged old one.  Reading skips blank lines and lines starting
  with ``#``; every problem is one :class:`~gonio.errors.DataError` line naming
  the file, the line number and what would be accepted.  phi may be any finite
  number of degrees; theta must lie in [0, 180].
"""

from __future__ import annotations

import contextlib
import os
import re
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gonio.errors import DataError
from gonio.geometry import cartesian_to_spherical, spherical_to_cartesian

__all__ = [
    "ANGLE_COLUMNS",
    "BRDFSamples",
    "concat",
    "csv_columns",
    "default_channels",
    "read_csv",
    "write_csv",
]

#: The first four columns of every interchange CSV, in this order (degrees).
ANGLE_COLUMNS = ("theta_i", "phi_i", "theta_o", "phi_o")

_UNIT_TOLERANCE = 1e-6
_CHANNEL_NAME = re.compile(r"[^\s,\"'#]+")
_CSV_GRAMMAR = (
    "theta_i,phi_i,theta_o,phi_o, then one value column per channel (f for a single "
    "channel named f, else f_<channel>,...), then optionally the matching uncertainty "
    "columns (sigma, or sigma_<channel>,...), then optionally pose; "
    "e.g. theta_i,phi_i,theta_o,phi_o,f_r,f_g,f_b,sigma_r,sigma_g,sigma_b,pose"
)


def default_channels(n_channels: int) -> tuple[str, ...]:
    """Channel names used when none are given.

    Parameters
    ----------
    n_channels:
        Number of channels C (>= 1).

    Returns
    -------
    tuple of str
        ``("f",)`` for C = 1, ``("r", "g", "b")`` for C = 3, else
        ``("c0", "c1", ..., "c<C-1>")``.
    """
    if n_channels < 1:
        raise DataError(f"BRDFSamples needs at least one channel (got {n_channels})")
    if n_channels == 1:
        return ("f",)
    if n_channels == 3:
        return ("r", "g", "b")
    return tuple(f"c{k}" for k in range(n_channels))


def csv_columns(channels: Sequence[str], with_sigma: bool, with_pose: bool = True) -> list[str]:
    """The interchange-CSV header for these channels.

    Parameters
    ----------
    channels:
        Channel names, in order.
    with_sigma:
        Include the uncertainty columns.
    with_pose:
        Include the final ``pose`` column.

    Returns
    -------
    list of str
        Column names, e.g. ``["theta_i", "phi_i", "theta_o", "phi_o", "f"]``.
    """
    channels = tuple(channels)
    if channels == ("f",):
        values, sigmas = ["f"], ["sigma"]
    else:
        values = [f"f_{c}" for c in channels]
        sigmas = [f"sigma_{c}" for c in channels]
    return [
        *ANGLE_COLUMNS,
        *values,
        *(sigmas if with_sigma else []),
        *(["pose"] if with_pose else []),
    ]


# --------------------------------------------------------------------------- validation


def _float_array(field: str, data: Any) -> np.ndarray:
    try:
        array = np.array(data, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise DataError(f"BRDFSamples.{field}: expected an array of numbers ({exc})") from None
    return array


def _check_finite(field: str, array: np.ndarray) -> None:
    bad = ~np.isfinite(array)
    if bad.any():
        rows = bad.reshape(bad.shape[0], -1).any(axis=1)
        row = int(np.flatnonzero(rows)[0])
        offending = array.reshape(array.shape[0], -1)[row][bad.reshape(bad.shape[0], -1)[row]][0]
        raise DataError(
            f"BRDFSamples.{field}: row {row} is not finite ({offending}); "
            "every entry must be a finite number"
        )


def _check_channels(channels: Any, n_channels: int) -> tuple[str, ...]:
    if channels is None:
        return default_channels(n_channels)
    if isinstance(channels, str):
        raise DataError(
            f"BRDFSamples.channels: expected a sequence of channel names, not the string "
            f"{channels!r} (write ({channels!r},) for one channel)"
        )
    names = tuple(channels)
    if len(names) != n_channels:
        raise DataError(
            f"BRDFSamples.channels: expected {n_channels} names, one per value column "
            f"(got {len(names)}: {names!r})"
        )
    for name in names:
        if not isinstance(name, str) or not _CHANNEL_NAME.fullmatch(name):
            raise DataError(
                "BRDFSamples.channels: each name must be a non-empty string without commas, "
                f"quotes, '#' or whitespace (got {name!r})"
            )
    if len(set(names)) != len(names):
        duplicate = next(name for name in names if names.count(name) > 1)
        raise DataError(
            f"BRDFSamples.channels: names must be unique (got {duplicate!r} twice in {names!r})"
        )
    return names


def _check_pose(pose: Any, n: int) -> np.ndarray:
    if pose is None:
        array = np.zeros(n, dtype=np.int64)
    else:
        raw = np.asarray(pose)
        if raw.size == 0:
            raw = raw.astype(np.int64)
        if raw.dtype.kind in "iu":
            array = raw.astype(np.int64, copy=True)
        elif (
            raw.dtype.kind == "f"
            and bool(np.all(np.isfinite(raw)))
            and bool(np.all(raw == np.round(raw)))
        ):
            array = raw.astype(np.int64)
        else:
            raise DataError(
                "BRDFSamples.pose: expected non-negative integer pose indices "
                f"(got dtype {raw.dtype})"
            )
        if array.shape != (n,):
            raise DataError(f"BRDFSamples.pose: expected shape ({n},) (got {array.shape})")
        if n and array.min() < 0:
            row = int(np.flatnonzero(array < 0)[0])
            raise DataError(
                f"BRDFSamples.pose: row {row} is {array[row]}; pose indices must be >= 0"
            )
    array.setflags(write=False)
    return array


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


# --------------------------------------------------------------------------- the value


@dataclass(frozen=True, eq=False)
class BRDFSamples:
    """N BRDF samples in C channels, as a struct of read-only arrays.

    Attributes
    ----------
    wi:
        (N, 3) unit vectors towards the light, in the sample frame (z = normal).
    wo:
        (N, 3) unit vectors towards the camera, in the sample frame.
    value:
        (N, C) BRDF in 1/sr (may be negative from noise).  ``(N,)`` on input
        means one channel.
    sigma:
        (N, C) one-sigma uncertainty of ``value`` in 1/sr, >= 0; ``None`` when
        unknown.
    pose:
        (N,) int64 index (>= 0) of the pose that produced each sample;
        ``None`` on input means all zeros.
    channels:
        C unique channel names; ``None`` on input means
        :func:`default_channels`.

    Raises
    ------
    DataError
        Shapes disagree, an entry is NaN or infinite (the message names the
        field and the first bad row), a direction is not of unit length within
        1e-6, a sigma is negative, or the channel names are invalid.
    """

    wi: np.ndarray
    wo: np.ndarray
    value: np.ndarray
    sigma: np.ndarray | None = None
    pose: np.ndarray = None  # type: ignore[assignment]  # None -> zeros
    channels: tuple[str, ...] = None  # type: ignore[assignment]  # None -> defaults

    def __post_init__(self) -> None:
        wi = _float_array("wi", self.wi)
        if wi.ndim != 2 or wi.shape[1] != 3:
            raise DataError(f"BRDFSamples.wi: expected shape (N, 3) (got {wi.shape})")
        n = wi.shape[0]
        wo = _float_array("wo", self.wo)
        if wo.shape != (n, 3):
            raise DataError(f"BRDFSamples.wo: expected shape ({n}, 3) like wi (got {wo.shape})")
        value = _float_array("value", self.value)
        if value.ndim == 1:
            value = value.reshape(-1, 1)
        if value.ndim != 2 or value.shape[0] != n or value.shape[1] < 1:
            raise DataError(
                f"BRDFSamples.value: expected shape ({n}, C) with C >= 1, or ({n},) "
                f"(got {value.shape})"
            )
        sigma = None
        if self.sigma is not None:
            sigma = _float_array("sigma", self.sigma)
            if sigma.ndim == 1:
                sigma = sigma.reshape(-1, 1)
            if sigma.shape != value.shape:
                raise DataError(
                    f"BRDFSamples.sigma: expected shape {value.shape} like value "
                    f"(got {sigma.shape})"
                )
        for field, array in (("wi", wi), ("wo", wo), ("value", value), ("sigma", sigma)):
            if array is not None:
                _check_finite(field, array)
        for field, array in (("wi", wi), ("wo", wo)):
            off = np.abs(np.linalg.norm(array, axis=1) - 1.0) > _UNIT_TOLERANCE
            if off.any():
                row = int(np.flatnonzero(off)[0])
                raise DataError(
                    f"BRDFSamples.{field}: row {row} has length "
                    f"{float(np.linalg.norm(array[row])):.9g}; directions must be unit "
                    f"vectors (length 1 within {_UNIT_TOLERANCE:g})"
                )
        if sigma is not None and (sigma < 0.0).any():
            row = int(np.flatnonzero((sigma < 0.0).any(axis=1))[0])
            raise DataError(
                f"BRDFSamples.sigma: row {row} is negative ({sigma[row].min()!r}); "
                "uncertainties must be >= 0"
            )
        pose = _check_pose(self.pose, n)
        channels = _check_channels(self.channels, value.shape[1])
        object.__setattr__(self, "wi", _readonly(wi))
        object.__setattr__(self, "wo", _readonly(wo))
        object.__setattr__(self, "value", _readonly(value))
        object.__setattr__(self, "sigma", None if sigma is None else _readonly(sigma))
        object.__setattr__(self, "pose", pose)
        object.__setattr__(self, "channels", channels)

    # ------------------------------------------------------------------ basics

    def __len__(self) -> int:
        return int(self.wi.shape[0])

    @property
    def n_channels(self) -> int:
        """Number of channels C."""
        return len(self.channels)

    @property
    def has_sigma(self) -> bool:
        """True when the uncertainties are known."""
        return self.sigma is not None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BRDFSamples):
            return NotImplemented
        if self.channels != other.channels or self.has_sigma != other.has_sigma:
            return False
        pairs = [(self.wi, other.wi), (self.wo, other.wo), (self.value, other.value)]
        pairs.append((self.pose, other.pose))
        if self.sigma is not None and other.sigma is not None:
            pairs.append((self.sigma, other.sigma))
        return all(np.array_equal(a, b) for a, b in pairs)

    __hash__ = None  # type: ignore[assignment]  # holds arrays; equality is by value

    def __repr__(self) -> str:
        return (
            f"BRDFSamples(n={len(self)}, channels={self.channels!r}, "
            f"sigma={'known' if self.has_sigma else 'unknown'})"
        )

    # ------------------------------------------------------------------ selection

    def _indices(self, selection: Any) -> np.ndarray:
        n = len(self)
        if isinstance(selection, slice):
            return np.arange(n)[selection]
        index = np.asarray(selection)
        if index.dtype == np.bool_:
            if index.shape != (n,):
                raise DataError(
                    f"BRDFSamples selection: a boolean mask must have shape ({n},) "
                    f"(got {index.shape})"
                )
            return np.flatnonzero(index)
        if index.size == 0:
            return np.zeros(0, dtype=np.int64)
        if index.dtype.kind not in "iu" or index.ndim > 1:
            raise DataError(
                f"BRDFSamples selection: expected a boolean mask of shape ({n},), integer "
                f"indices or a slice (got an array of dtype {index.dtype}, shape {index.shape})"
            )
        index = index.reshape(-1).astype(np.int64)
        out = (index < -n) | (index >= n)
        if out.any():
            raise DataError(
                f"BRDFSamples selection: index {int(index[out][0])} is out of range for "
                f"{n} samples (accepted: {-n} .. {n - 1})"
            )
        return index

    def filter(self, selection: Any) -> BRDFSamples:
        """The samples picked by a mask, indices or a slice.

        Parameters
        ----------
        selection:
            A boolean mask of shape (N,), an integer index or array of indices
            (negative counts from the end), or a slice.

        Returns
        -------
        BRDFSamples
            The selected samples, in selection order, with the same channels.
        """
        index = self._indices(selection)
        return BRDFSamples(
            wi=self.wi[index],
            wo=self.wo[index],
            value=self.value[index],
            sigma=None if self.sigma is None else self.sigma[index],
            pose=self.pose[index],
            channels=self.channels,
        )

    def __getitem__(self, selection: Any) -> BRDFSamples:
        return self.filter(selection)

    def select_channels(self, names: str | Iterable[str]) -> BRDFSamples:
        """The same samples restricted to (and ordered as) the named channels.

        Parameters
        ----------
        names:
            One channel name or a sequence of them.

        Raises
        ------
        DataError
            A name is not one of :attr:`channels`, or no name is given.
        """
        wanted = (names,) if isinstance(names, str) else tuple(names)
        if not wanted:
            raise DataError(
                f"select_channels: name at least one channel; accepted: {', '.join(self.channels)}"
            )
        for name in wanted:
            if name not in self.channels:
                raise DataError(
                    f"select_channels: unknown channel {name!r}; accepted: "
                    f"{', '.join(self.channels)}"
                )
        columns = [self.channels.index(name) for name in wanted]
        return BRDFSamples(
            wi=self.wi,
            wo=self.wo,
            value=self.value[:, columns],
            sigma=None if self.sigma is None else self.sigma[:, columns],
            pose=self.pose,
            channels=wanted,
        )

    @classmethod
    def concat(cls, *samples: BRDFSamples) -> BRDFSamples:
        """Concatenate samples end to end; see :func:`concat`."""
        return concat(*samples)

    # ------------------------------------------------------------------ angles

    @classmethod
    def from_angles(
        cls,
        theta_i: Any,
        phi_i: Any,
        theta_o: Any,
        phi_o: Any,
        value: Any,
        sigma: Any = None,
        pose: Any = None,
        channels: Sequence[str] | None = None,
    ) -> BRDFSamples:
        """Build samples from spherical angles.

        Parameters
        ----------
        theta_i, phi_i, theta_o, phi_o:
            Polar angles from the normal and azimuths of the light and camera
            directions, in radians, shape (N,) or broadcastable to it.
        value:
            (N, C) BRDF in 1/sr; (N,) means one channel.
        sigma:
            Uncertainty like ``value`` in 1/sr, or None.
        pose, channels:
            As in :class:`BRDFSamples`.
        """
        arrays = {
            name: _float_array(name, data)
            for name, data in zip(ANGLE_COLUMNS, (theta_i, phi_i, theta_o, phi_o), strict=True)
        }
        try:
            broadcast = np.broadcast_arrays(*arrays.values())
        except ValueError:
            shapes = ", ".join(f"{k} {v.shape}" for k, v in arrays.items())
            raise DataError(f"from_angles: angle arrays do not broadcast ({shapes})") from None
        angles = [np.atleast_1d(a) for a in broadcast]
        if angles[0].ndim != 1:
            raise DataError(f"from_angles: expected 1-D angle arrays (got {angles[0].shape})")
        for name, array in zip(ANGLE_COLUMNS, angles, strict=True):
            _check_finite(name, array)
        ti, pi, to, po = angles
        return cls(
            wi=spherical_to_cartesian(ti, pi),
            wo=spherical_to_cartesian(to, po),
            value=value,
            sigma=sigma,
            pose=pose,
            channels=channels,  # type: ignore[arg-type]  # validated in __post_init__
        )

    def angles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Spherical angles of the directions, in radians.

        Returns
        -------
        theta_i, phi_i, theta_o, phi_o : ndarray, shape (N,)
            Polar angles in [0, pi] and azimuths in [0, 2 pi); the azimuth is 0
            at a pole.
        """
        theta_i, phi_i = cartesian_to_spherical(self.wi)
        theta_o, phi_o = cartesian_to_spherical(self.wo)
        return theta_i, phi_i, theta_o, phi_o

    # ------------------------------------------------------------------ CSV

    def to_csv(self, path: str | os.PathLike[str]) -> None:
        """Write the interchange CSV atomically; see :func:`write_csv`."""
        write_csv(self, path)

    @classmethod
    def read_csv(cls, path: str | os.PathLike[str]) -> BRDFSamples:
        """Read an interchange CSV; see :func:`read_csv`."""
        return read_csv(path)


def concat(*samples: BRDFSamples | Iterable[BRDFSamples]) -> BRDFSamples:
    """Concatenate samples end to end.

    Parameters
    ----------
    *samples:
        One or more :class:`BRDFSamples` (or a single iterable of them), all
        with the same channels in the same order, and either all with or all
        without sigma.  Pose indices are kept as they are.

    Raises
    ------
    DataError
        No input, differing channels, or a mix of known and unknown sigma.
    """
    if len(samples) == 1 and not isinstance(samples[0], BRDFSamples):
        parts: list[Any] = list(samples[0])
    else:
        parts = list(samples)
    if not parts:
        raise DataError("concat: expected at least one BRDFSamples (got none)")
    for part in parts:
        if not isinstance(part, BRDFSamples):
            raise TypeError(f"concat: expected BRDFSamples (got {type(part).__name__})")
    first = parts[0]
    for k, part in enumerate(parts[1:], start=1):
        if part.channels != first.channels:
            raise DataError(
                f"concat: input {k} has channels {part.channels!r}; every input must have "
                f"the channels of input 0, {first.channels!r}"
            )
        if part.has_sigma != first.has_sigma:
            with_sigma = [i for i, p in enumerate(parts) if p.has_sigma]
            without = [i for i, p in enumerate(parts) if not p.has_sigma]
            raise DataError(
                "concat: cannot mix samples with and without sigma (inputs "
                f"{with_sigma} have sigma, inputs {without} do not); drop sigma from all "
                "or supply it for all"
            )
    return BRDFSamples(
        wi=np.concatenate([p.wi for p in parts]),
        wo=np.concatenate([p.wo for p in parts]),
        value=np.concatenate([p.value for p in parts]),
        sigma=None if first.sigma is None else np.concatenate([p.sigma for p in parts]),  # type: ignore[misc]
        pose=np.concatenate([p.pose for p in parts]),
        channels=first.channels,
    )


# --------------------------------------------------------------------------- CSV I/O

_WRITE_CHUNK = 65536  # rows formatted at a time


def write_csv(samples: BRDFSamples, path: str | os.PathLike[str]) -> None:
    """Write samples as an interchange CSV, atomically.

    The file holds the header of :func:`csv_columns` (with ``pose``), then one
    row per sample: angles in degrees, values and sigmas in 1/sr written so
    they read back exactly.  The data go to a temporary file in the same
    directory, which replaces ``path`` only once complete.

    Parameters
    ----------
    samples:
        The samples to write.
    path:
        Destination file; replaced if it exists.

    Raises
    ------
    DataError
        The file cannot be written (the message names it); ``path`` is then
        untouched and no temporary file remains.
    """
    path = Path(path)
    columns = csv_columns(samples.channels, samples.has_sigma)
    theta_i, phi_i, theta_o, phi_o = samples.angles()
    parts = [np.degrees(a)[:, None] for a in (theta_i, phi_i, theta_o, phi_o)]
    parts.append(samples.value)
    if samples.sigma is not None:
        parts.append(samples.sigma)
    parts.append(samples.pose.astype(np.float64)[:, None])
    table = np.hstack(parts) if len(samples) else np.zeros((0, len(columns)))
    row_format = ",".join(["%r"] * (len(columns) - 1) + ["%d"])

    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with open(fd, "w", encoding="utf-8", newline="\n") as out:
            out.write(",".join(columns) + "\n")
            for start in range(0, len(table), _WRITE_CHUNK):
                rows = table[start : start + _WRITE_CHUNK].tolist()
                out.write("".join([row_format % tuple(row) + "\n" for row in rows]))
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            reason = exc.strerror or str(exc)
            raise DataError(f"{path}: cannot write samples CSV: {reason}") from exc
        raise


def _parse_header(path: Path, lineno: int, line: str) -> tuple[tuple[str, ...], bool, bool, int]:
    """Channels, has_sigma, has_pose and column count from a header line."""
    cells = [cell.strip() for cell in line.split(",")]

    def fail(detail: str) -> DataError:
        return DataError(
            f"{path}:{lineno}: {detail}; expected a header {_CSV_GRAMMAR} (got {line.strip()!r})"
        )

    if tuple(cells[:4]) != ANGLE_COLUMNS:
        raise fail("the header must start with theta_i,phi_i,theta_o,phi_o")
    rest = cells[4:]
    has_pose = bool(rest) and rest[-1] == "pose"
    if has_pose:
        rest = rest[:-1]
    if rest[:1] == ["f"]:
        channels: tuple[str, ...] = ("f",)
    else:
        channels = ()
        for cell in rest:
            if not cell.startswith("f_"):
                break
            channels += (cell[2:],)
    if not channels:
        raise fail("no value column (f or f_<channel>) after the angles")
    try:
        _check_channels(channels, len(channels))
    except DataError as exc:
        raise fail(f"bad channel names in the value columns ({exc})") from None
    sigma_cells = rest[len(channels) :]
    expected_sigma = csv_columns(channels, with_sigma=True, with_pose=False)[4 + len(channels) :]
    if sigma_cells and sigma_cells != expected_sigma:
        raise fail(
            f"after the value columns expected the matching uncertainty columns "
            f"{','.join(expected_sigma)}, then optionally pose, and nothing else "
            f"(got {','.join(sigma_cells)})"
        )
    return channels, bool(sigma_cells), has_pose, len(cells)


def read_csv(path: str | os.PathLike[str]) -> BRDFSamples:
    """Read an interchange CSV.

    Blank lines and lines whose first non-blank character is ``#`` are
    skipped.  The first other line is the header (see :func:`csv_columns`;
    ``sigma`` and ``pose`` columns are optional), each following line one
    sample with theta in [0, 180] degrees, any finite phi in degrees, finite
    values in 1/sr, sigmas >= 0 and integer poses >= 0.

    Parameters
    ----------
    path:
        The CSV file.

    Returns
    -------
    BRDFSamples
        Directions converted from degrees; pose 0 where there is no pose column.

    Raises
    ------
    DataError
        Any problem, as one line naming the file, the line number and what
        would be accepted.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DataError(f"{path}: cannot read samples CSV: {exc.strerror or exc}") from exc
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        lineno = raw[: exc.start].count(b"\n") + 1
        raise DataError(
            f"{path}:{lineno}: not UTF-8 text; expected a samples CSV ({_CSV_GRAMMAR})"
        ) from None

    header: tuple[tuple[str, ...], bool, bool, int] | None = None
    rows: list[list[str]] = []
    linenos: list[int] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        if header is None:
            header = _parse_header(path, lineno, line)
            continue
        cells = line.split(",")
        if len(cells) != header[3]:
            raise DataError(
                f"{path}:{lineno}: expected {header[3]} comma-separated values, one per header "
                f"column (got {len(cells)})"
            )
        rows.append(cells)
        linenos.append(lineno)
    if header is None:
        raise DataError(
            f"{path}: no header line (the file is empty or holds only comments); "
            f"expected {_CSV_GRAMMAR}"
        )
    channels, has_sigma, has_pose, n_columns = header
    names = csv_columns(channels, has_sigma, has_pose)
    cells_array = np.array(rows, dtype=str).reshape(len(rows), n_columns)
    n_float = n_columns - (1 if has_pose else 0)

    def fail(row: int, column: int, detail: str) -> DataError:
        cell = cells_array[row, column].strip()
        return DataError(f"{path}:{linenos[row]}: column {names[column]} is {cell!r}; {detail}")

    try:
        numbers = cells_array[:, :n_float].astype(np.float64)
    except ValueError:
        for row in range(len(rows)):  # error path only: find the first bad cell
            for column in range(n_float):
                try:
                    float(cells_array[row, column])
                except ValueError:
                    raise fail(row, column, "expected a finite decimal number") from None
        raise  # pragma: no cover - numpy and float() agree on what a number is
    bad = ~np.isfinite(numbers)
    if bad.any():
        row, column = np.argwhere(bad)[0]
        raise fail(int(row), int(column), "expected a finite decimal number")
    for column in (0, 2):
        out = (numbers[:, column] < 0.0) | (numbers[:, column] > 180.0)
        if out.any():
            row = int(np.flatnonzero(out)[0])
            raise fail(row, column, "expected a polar angle in degrees within [0, 180]")
    n_channels = len(channels)
    value = numbers[:, 4 : 4 + n_channels]
    sigma = numbers[:, 4 + n_channels : 4 + 2 * n_channels] if has_sigma else None
    if sigma is not None and (sigma < 0.0).any():
        row, column = np.argwhere(sigma < 0.0)[0]
        raise fail(int(row), 4 + n_channels + int(column), "expected an uncertainty >= 0")
    pose = None
    if has_pose:
        column = n_columns - 1
        try:
            pose = cells_array[:, column].astype(np.int64)
        except (ValueError, OverflowError):
            pose = None
        if pose is None or (pose < 0).any():
            for row in range(len(rows)):  # error path only: find the first bad cell
                if not re.fullmatch(r"\+?[0-9]{1,18}", cells_array[row, column].strip()):
                    raise fail(row, column, "expected a pose index, an integer >= 0")
            raise fail(0, column, "expected a pose index, an integer >= 0")  # pragma: no cover
    radians = np.radians(numbers[:, :4])
    try:
        return BRDFSamples.from_angles(
            radians[:, 0],
            radians[:, 1],
            radians[:, 2],
            radians[:, 3],
            value,
            sigma=sigma,
            pose=pose,
            channels=channels,
        )
    except DataError as exc:  # pragma: no cover - every row was checked above
        raise DataError(f"{path}: {exc}") from exc
