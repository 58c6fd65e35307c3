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


def check_output_file(path: str | os.PathLike, overwrite: bool = False) -> Path:
    """`path` as a Path if a regular file may be written there; OutputError naming the problem otherwise.

    Refused: an existing file without `overwrite`; anything that exists and is not a regular file
    (a folder, a device node, a socket); a name ending in a path separator; a folder that cannot be
    created or written.
    """
    text = os.fspath(path)
    if text.endswith(("/", os.sep)):
        raise OutputError(f"{text} names a folder; give a file name")
    path = Path(text)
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
        os.replace(tmp, path)
    except OutputError:
        tmp.unlink(missing_ok=True)
        raise
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    except BaseException:  # including Ctrl-C
        tmp.unlink(missing_ok=True)
        raise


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
