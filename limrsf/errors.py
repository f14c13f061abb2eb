"""The one user-error type and its kinds per subsystem. Raised anywhere with a precise message; the CLI prints one
line and exits with code 2.

Every kind is a `LimrsfError`, so `except LimrsfError` still catches them all; a caller that cares can tell a
missing or malformed input (`InputError` and its kinds) from a calibration that the data cannot support
(`CalibrationError`) or an output that cannot be written (`OutputError`). Wrap a library's exception with
`raise SomeError(...) from exc`, so its cause stays in the traceback of a debugging run.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path


class LimrsfError(Exception):
    """A problem with the user's input (missing file, bad format, degenerate data), not a bug.

    `path`, when given, is the file or folder at fault and leads the message.
    """

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.path = None if path is None else str(path)

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message


class ConfigError(LimrsfError):
    """A configuration file, `--set` override or option value that is unknown or out of range."""


class InputError(LimrsfError):
    """An input file or folder that is missing, unreadable or malformed."""


class PcapError(InputError):
    """An Ouster capture: the pcap, its metadata JSON, or packets that do not match the metadata."""


class BagError(InputError):
    """A ROS1 or ROS2 bag: its storage, topics or messages."""


class SessionError(InputError):
    """A session folder: session.yaml, frames.csv, its images or calibration captures."""


class DeviceError(LimrsfError):
    """A live sensor or camera that cannot be found, configured or streamed from."""


class CalibrationError(LimrsfError):
    """Calibration data that cannot determine the answer: too few, degenerate or disagreeing views or pairs."""


class FusionError(LimrsfError):
    """Colourising and mapping: no overlap in time, no poses, camera and LiDAR that never meet."""


class MeshError(LimrsfError):
    """Meshing a cloud: no usable points, too few for the chosen parameters, or Poisson out of memory."""


class EvalError(LimrsfError):
    """Evaluating outputs: cloud and mesh that do not overlap, images that cannot be compared, another session's truth."""


class ServeError(LimrsfError):
    """Serving the mesh to headsets: a port in use or not ours to bind, a viewer certificate that will not load."""


class AuditError(LimrsfError):
    """Auditing many sessions: a Dask scheduler that cannot be reached, a cluster that cannot be started."""


class OutputError(LimrsfError):
    """An output that cannot be written: unwritable folder, a folder where a file should go, a full disk."""


def require_file(path: str | Path, what: str = "file") -> Path:
    """Return `path` as a Path if it is an existing file, else raise InputError naming it."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"no such {what}", p)
    if not p.is_file():
        raise InputError(f"is not a {what}", p)
    return p


def require_dir(path: str | Path, what: str = "folder") -> Path:
    """Return `path` as a Path if it is an existing directory, else raise InputError naming it."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"no such {what}", p)
    if not p.is_dir():
        raise InputError(f"is not a {what}", p)
    return p


@contextlib.contextmanager
def naming(path: str | Path) -> Iterator[None]:
    """Within the block, a LimrsfError that names no file is raised again naming `path` (the input it is about),
    of the same kind."""
    try:
        yield
    except LimrsfError as exc:
        if exc.path is not None:
            raise
        raise type(exc)(exc.message, path) from exc
