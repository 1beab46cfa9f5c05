"""Atomic writes: a reader sees the old file or the complete new one, never a partial file.

Everything lands in a temporary sibling first and is moved into place with :func:`os.replace`, which is atomic
on POSIX file systems; an interrupted write (even SIGKILL) leaves at most a hidden ``.NAME.tmp-HOST-PID-*``
sibling, which the next write of the same destination removes once that process is gone. Temporaries of other
hosts (shared file systems) and of live processes are left alone. The result gets the permissions a plain
``open`` or ``mkdir`` would give it under the process umask (temporaries are created private), so a registry or
report written here is as readable as any other file of the user's.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .validation import BciBrakeError, ValidationError, check_output_dir


class OutputError(BciBrakeError, OSError):
    """The destination cannot be written (missing parent, permissions, disk full)."""


def _read_umask() -> int:
    mask = os.umask(0o022)  # the only portable way to read it is to set it
    os.umask(mask)
    return mask


#: The process umask, read once at import (reading it sets it for an instant, which threads could see).
_UMASK = _read_umask()


def _check_parent(path: Path) -> None:
    parent = path.parent
    try:
        check_output_dir(parent, "output folder")
        parent.mkdir(parents=True, exist_ok=True)
    except ValidationError as exc:
        raise OutputError(str(exc)) from None
    except OSError as exc:
        reason = exc.strerror or exc
        raise OutputError(f"output folder: expected a writable directory, got {reason} on {parent}") from None


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to `path`; on success it replaces `path`, on error it is removed.

    Parameters
    ----------
    path : path-like
        Final destination (a file).
    suffix : str, optional
        Suffix of the temporary name (default: the destination's), for writers that infer format from it.
    """
    path = Path(path)
    _check_parent(path)
    _remove_stale(path)
    fd, tmp = tempfile.mkstemp(prefix=_tmp_prefix(path), suffix=suffix or path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        _fsync(tmp_path)
        os.chmod(tmp_path, 0o666 & ~_UMASK)
        os.replace(tmp_path, path)
    except OSError as exc:
        tmp_path.unlink(missing_ok=True)
        if isinstance(exc, BciBrakeError):
            raise
        raise OutputError(f"{path}: could not write ({exc.strerror or exc})") from exc
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary directory next to `path`; on success it becomes `path` (replacing an existing one)."""
    path = Path(path)
    _check_parent(path)
    _remove_stale(path)
    tmp = Path(tempfile.mkdtemp(prefix=_tmp_prefix(path), dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_UMASK)
        if path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, BciBrakeError):
            raise
        raise OutputError(f"{path}: could not write ({exc.strerror or exc})") from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _tmp_prefix(path: Path) -> str:
    return f".{path.name}.tmp-{_host()}-{os.getpid()}-"


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9]", "_", socket.gethostname())[:32] or "host"


def _remove_stale(path: Path) -> None:
    """Delete temporaries of `path` left by processes of this host that no longer run (killed writers)."""
    pattern = re.compile(rf"^\.{re.escape(path.name)}\.tmp-{re.escape(_host())}-(\d+)-")
    try:
        siblings = list(path.parent.iterdir())
    except OSError:
        return
    for sibling in siblings:
        m = pattern.match(sibling.name)
        if m is None or int(m.group(1)) == os.getpid() or _alive(int(m.group(1))):
            continue
        if sibling.is_dir() and not sibling.is_symlink():
            shutil.rmtree(sibling, ignore_errors=True)
        else:
            sibling.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def _fsync(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())
