"""Atomic writes: a reader sees the old file or the complete new one, never a partial file.

Everything lands in a temporary sibling first and is moved into place with :func:`os.replace`, which is atomic
on POSIX file systems; a directory that replaces an existing one is swapped in with Linux's
``renameat2(RENAME_EXCHANGE)``, also atomic, and where the system or file system lacks it (NFS, macOS) the old
directory is moved aside first and put back if the new one cannot take its place (a reader may then miss it
for an instant). An interrupted write (even SIGKILL) leaves at most a hidden ``.NAME.tmp-HOST-PID-*`` or
``.NAME.old-HOST-PID`` sibling, which the next write of the same destination removes once that process is gone.
Temporaries of other hosts (shared file systems) and of live processes are left alone. The result gets the
permissions a plain ``open`` or ``mkdir`` would give it under the process umask (temporaries are created private),
so a registry or report written here is as readable as any other file of the user's.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import shutil
import socket
import stat
import sys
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
        if not path.exists() and not path.is_symlink():
            os.replace(tmp, path)
        elif _exchange(tmp, path):
            _remove(tmp)  # it now holds the old directory
        else:
            old = path.with_name(f".{path.name}.old-{_host()}-{os.getpid()}")
            os.replace(path, old)
            try:
                os.replace(tmp, path)
            except BaseException:  # a failed rename, or a Ctrl-C between the two: the old directory back
                os.replace(old, path)
                raise
            _remove(old)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, BciBrakeError):
            raise
        raise OutputError(f"{path}: could not write ({exc.strerror or exc})") from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths atomically (Linux ``renameat2`` with ``RENAME_EXCHANGE``); False where the C
    library, the kernel or the file system does not offer it."""
    if sys.platform != "linux":
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):  # a C library without the wrapper (glibc < 2.28, some musl builds)
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _tmp_prefix(path: Path) -> str:
    return owned_prefix(f".{path.name}.tmp")


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9]", "_", socket.gethostname())[:32] or "host"


def _remove_stale(path: Path) -> None:
    """Delete temporaries (and set-aside old directories) of `path` left by processes of this host that no longer
    run (killed writers)."""
    remove_orphans(path.parent, rf"\.{re.escape(path.name)}\.(?:tmp|old)")


def owned_prefix(stem: str) -> str:
    """``STEM-HOST-PID-``: a name prefix for temporaries that says which process of which host made them, so
    :func:`remove_orphans` can tell a killed process's leftovers from a running one's."""
    return f"{stem}-{_host()}-{os.getpid()}-"


def remove_orphans(folder: Path, stem: str) -> None:
    """Delete the entries of `folder` named by :func:`owned_prefix` for the regular expression `stem` whose
    process, on this host, no longer runs (a SIGKILL or SIGTERM runs no ``finally``); in a sticky folder (a
    shared /tmp) only this user's, and an entry that cannot be removed is left.

    Parameters
    ----------
    folder : Path
    stem : str
        Regular expression of the names' stem.
    """
    pattern = re.compile(rf"^{stem}-{re.escape(_host())}-(\d+)(?:-|$)")
    try:
        entries = list(Path(folder).iterdir())
        # a sticky folder (/tmp) is shared: another user's entries there are theirs to remove
        shared = hasattr(os, "getuid") and bool(Path(folder).stat().st_mode & stat.S_ISVTX)
    except OSError:
        return
    for entry in entries:
        m = pattern.match(entry.name)
        if m is None or int(m.group(1)) == os.getpid() or _alive(int(m.group(1))):
            continue
        try:
            if not shared or entry.lstat().st_uid == os.getuid():
                _remove(entry)
        except OSError:  # one that cannot be removed is left, rather than stopping the caller
            continue


def _alive(pid: int) -> bool:
    if sys.platform == "win32":  # os.kill(pid, 0) sends CTRL_C_EVENT there (or kills): no probe, so kept
        return True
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
