"""Stored files: atomic writes and the readers that refuse anything but plain data.

Agents, checkpoints and results are written with :func:`atomic_write` (readers see the old
file or the new, never half of one) and read back with :func:`read_npz` and its checks. A
stored file is untrusted input (results folders are shared, copied, downloaded), so nothing in
it is ever unpickled, and a file that is not what it claims to be is refused with a
:class:`StoredFileError` that names it.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import os
import tempfile
import zipfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = ["StoredFileError", "atomic_write", "current_umask", "json_member", "read_npz",
           "require_format", "require_members", "stored_fields"]


def current_umask() -> int:
    """The process's umask, read without changing it where the system allows.

    ``os.umask`` can only read the mask by setting another; a thread creating a file in that
    window would get the wrong permissions. Linux publishes the mask in ``/proc/self/status``
    (``Umask:``, since 4.7), which is read each time; elsewhere the mask is read once, on first
    use, by setting the restrictive ``0o077`` for an instant (never a permissive one).
    """
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return _umask_by_setting()


@functools.cache
def _umask_by_setting() -> int:
    mask = os.umask(0o077)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], object]) -> Path:
    """Write a file through ``write(fileobj)`` so readers see the old file or the new, never half.

    The data go to a temporary file in the target folder, which then replaces the target in one
    ``os.replace`` (atomic on POSIX and Windows within one file system).
    """
    target = Path(path)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        # mkstemp gives 0600, which would be surprising on a results file
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, target)
    except BaseException:
        # Clean up the temporary file, then let the original error through unchanged.
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


# --------------------------------------------------------------------------- stored files
#
# Agents and checkpoints are plain data: arrays in an ``.npz`` (a zip of ``.npy`` members), one
# JSON text member, and torch state dicts as byte members read with ``weights_only=True``.
# Results folders are shared (a cluster file system, a copied store), so a stored file is
# untrusted input: nothing in it is ever unpickled, and a file that is not what it claims to
# be is refused with a :class:`StoredFileError` naming it.


class StoredFileError(ValueError):
    """A stored agent or checkpoint that is malformed or not of the expected kind.

    The message names the file and what is wrong with it, so a command can refuse the file in
    one line; the parsing library's own error is the ``__cause__``.
    """


def read_npz(path: str | os.PathLike[str], what: str,
             required: Sequence[str]) -> dict[str, np.ndarray]:
    """Every member of the ``.npz`` at ``path``, read without pickle; ``required`` must be there.

    ``np.load(..., allow_pickle=False)`` refuses object arrays, the one way an ``.npz`` member
    can carry code. Zip members that are not ``.npy`` files come back as raw bytes, never
    parsed. ``what`` names the expected kind of file in the error messages.
    """
    data = Path(path).read_bytes()
    if not zipfile.is_zipfile(io.BytesIO(data)):
        raise StoredFileError(f"{path} is not a {what}: not an .npz (zip) archive")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {name: np.array(npz[name]) for name in npz.files}
    except Exception as exc:  # any failure to parse these bytes (bad zip, header, pickle, ...)
        raise StoredFileError(f"{path} is not a {what}: {_one_line(exc)}") from exc
    require_members(arrays, required, path, what)
    return arrays


def require_members(arrays: Mapping[str, np.ndarray], required: Sequence[str], path: Any,
                    what: str) -> None:
    """Refuse :func:`read_npz`'s arrays if any of ``required`` is missing."""
    missing = [name for name in required if name not in arrays]
    if missing:
        raise StoredFileError(f"{path} is not a {what}: it lacks the members {missing} "
                              f"(it holds {sorted(arrays)})")


def json_member(arrays: Mapping[str, np.ndarray], name: str, path: Any,
                what: str) -> dict[str, Any]:
    """The JSON object stored as the text member ``name`` of :func:`read_npz`'s arrays."""
    value = arrays[name]
    if value.dtype.kind != "U" or value.ndim != 0:
        raise StoredFileError(f"{path} is not a {what}: member {name!r} must be JSON text, "
                              f"got an array of dtype {value.dtype} and shape {value.shape}")
    try:
        data = json.loads(str(value))
    except (ValueError, RecursionError) as exc:
        raise StoredFileError(f"{path} is not a {what}: member {name!r} is not JSON "
                              f"({_one_line(exc)})") from exc
    if not isinstance(data, dict):
        raise StoredFileError(f"{path} is not a {what}: member {name!r} must be a JSON "
                              f"object, got {type(data).__name__}")
    return data


def require_format(meta: Mapping[str, Any], fmt: str, path: Any) -> None:
    """Refuse a stored file whose ``format`` field is not ``fmt``."""
    if meta.get("format") != fmt:
        raise StoredFileError(f"{path} has format {meta.get('format')!r}, expected {fmt!r}")


@contextlib.contextmanager
def stored_fields(path: Any, what: str) -> Iterator[None]:
    """Report a missing or ill-typed field of the file at ``path`` as a :class:`StoredFileError`.

    The bare ``KeyError`` or ``TypeError`` would not name the file. Wrap only code that reads
    the file's fields: an env's own errors must not be blamed on it.
    """
    try:
        yield
    except StoredFileError:
        raise
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError) as exc:
        raise StoredFileError(f"{path} is not a valid {what}: {type(exc).__name__}: "
                              f"{_one_line(exc)}") from exc


def _one_line(exc: BaseException) -> str:
    """An error's message on one line (torch's state-dict errors span several)."""
    return " ".join(str(exc).split())
