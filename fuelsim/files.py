"""Files that appear only when complete, and the checks every output path goes through.

`atomic_output(path)` hands out a hidden temporary file beside `path` (same folder, so the final
rename is atomic) and renames it onto `path` only when the block finishes; any error, Ctrl-C
included, removes the temporary and leaves `path` as it was. Every writer of fuelsim (datasets,
exports, figures, manifests, splits, compiled libraries) goes through it or, for datasets that can be
resumed, through the same rename.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import secrets
import stat
from collections.abc import Iterator
from pathlib import Path

from fuelsim.errors import OutputError

try:  # POSIX advisory locks; Windows locks a byte of the file instead
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None
    import msvcrt


def output_path(text: str | os.PathLike) -> Path:
    """`text` as the Path of an output file; OutputError if it ends with a separator (names a folder).

    pathlib drops a trailing separator, so this check must see the text before any conversion."""
    text = os.fspath(text)
    if text.endswith(("/", os.sep)):
        raise OutputError(f"{text} names a folder; give a file name")
    return Path(text)


def check_output_file(path: str | os.PathLike, overwrite: bool = False) -> Path:
    """`path` as a Path if a regular file may be written there; OutputError naming the problem otherwise.

    Refused: an existing file without `overwrite`; anything that exists and is not a regular file
    (a folder, a device node, a socket); a name ending in a path separator; a folder that cannot be
    created or written.
    """
    path = output_path(path)
    try:
        mode = path.stat().st_mode
    except (FileNotFoundError, NotADirectoryError):  # absent, or a parent is not a folder (checked below)
        mode = None
    except OSError as exc:
        raise OutputError(f"cannot inspect {path}: {exc.strerror or exc}") from None
    if mode is not None:
        if stat.S_ISDIR(mode):
            raise OutputError(f"{path} is a folder; give a file name")
        if not stat.S_ISREG(mode):
            raise OutputError(f"{path} exists and is not a regular file; fuelsim writes only regular files")
        if not overwrite:
            raise OutputError(f"{path} exists; pass --overwrite to replace it")
    check_output_folder(path.parent)
    return path


def missing_input(path: str | os.PathLike) -> str | None:
    """Why `path` cannot be read as an input file ("no such file", "is a folder", ...), None if it can."""
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return f"{path}: no such file"
    except OSError as exc:
        return f"{path}: cannot be read ({exc.strerror or exc})"
    if stat.S_ISDIR(mode):
        return f"{path} is a folder, not a file"
    if not stat.S_ISREG(mode):
        return f"{path} is not a regular file"
    return None


def check_output_folder(folder: Path) -> None:
    """Create `folder` if needed; OutputError if that fails or it is not writable."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise OutputError(f"cannot create folder {folder}: a file of that name is in the way") from None
    except OSError as exc:
        raise OutputError(f"cannot create folder {folder}: {exc.strerror or exc}") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"folder {folder} is not writable")


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` when the block succeeds.

    The temporary has a unique hidden name, so concurrent writers of one target never share it. An
    OSError inside the block becomes OutputError naming `path`.
    """
    path = check_output_file(path, overwrite)
    tmp = _new_temporary(path)
    try:
        yield tmp
        durable_replace(tmp, path)
    except OutputError:
        tmp.unlink(missing_ok=True)
        raise
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    except BaseException:  # including Ctrl-C
        tmp.unlink(missing_ok=True)
        raise


def durable_replace(tmp: Path, path: Path) -> None:
    """Rename `tmp` onto `path` so that after a crash of the machine either the old or the complete
    new file is there: the data reaches the disk (fsync) before the rename, the rename after it."""
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    with contextlib.suppress(OSError):  # not every platform can open a folder (Windows)
        folder = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(folder)
        finally:
            os.close(folder)


def _new_temporary(path: Path) -> Path:
    """A new, empty, uniquely named hidden file beside `path` (created with the usual umask)."""
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        except OSError as exc:
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
        return tmp
    raise OutputError(f"cannot find a free temporary name beside {path}")


def write_text_atomically(path: str | os.PathLike, text: str) -> Path:
    """Write `text` (UTF-8) to `path` through `atomic_output`."""
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def sha256_file(path: str | os.PathLike, chunk_bytes: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in chunks (datasets are hundreds of MB)."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        while block := stream.read(chunk_bytes):
            digest.update(block)
    return digest.hexdigest()


def lock_path(path: Path) -> Path:
    """The hidden lock file that guards writing `path`."""
    return path.with_name(f".{path.name}.lock")


@contextlib.contextmanager
def exclusive_lock(path: str | os.PathLike, what: str = "") -> Iterator[Path]:
    """Hold an exclusive lock on writing `path` for the duration of the block.

    The lock is an advisory lock on a hidden file beside `path`, taken without waiting: a second
    writer fails at once with OutputError (exit 2), before it touches anything. The operating system
    releases the lock when its holder dies, even by kill -9, so a lock never outlives its process.
    The lock file is removed on release; a racing writer that opened the old one notices (the path
    then names another file) and tries again.
    """
    path = Path(path)
    lock = lock_path(path)
    check_output_folder(path.parent)
    for _ in range(10):
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise OutputError(f"cannot create the lock file {lock}: {exc.strerror or exc}") from None
        if not _try_lock(fd):
            holder = _read_holder(fd)
            os.close(fd)
            raise OutputError(f"{path} is being written by another fuelsim process{holder}; wait for it to finish")
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the file was replaced while we locked it: lock the new one
    else:
        raise OutputError(f"cannot lock {lock}: it keeps being replaced")
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}{(' ' + what) if what else ''}\n".encode())
        yield lock
    finally:
        with contextlib.suppress(OSError):
            os.unlink(lock)
        os.close(fd)  # closing releases the lock


def _try_lock(fd: int) -> bool:
    try:
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        else:  # pragma: no cover - Windows
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
    except OSError:
        return False
    return True


def _read_holder(fd: int) -> str:
    with contextlib.suppress(OSError, ValueError):
        text = os.pread(fd, 64, 0).decode(errors="replace").split()
        if text:
            return f" (pid {int(text[0])})"
    return ""
