"""The one atomic writer: write to a temporary sibling, then rename onto the target.

A killed or failed write never leaves a half-written file at the target, and whatever was
there stays untouched. A write the file system refuses (read-only location, full disk)
becomes a one-line UserError naming the path.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from dtbench.errors import UserError


def check_out_path(path: Path, force: bool) -> None:
    """Refuse to replace an existing output unless --force was given."""
    if Path(path).exists() and not force:
        raise UserError(f"{path} already exists: pass --force to replace it")


# what a file system answers when it will not take a write: read-only, no permission, full
REFUSALS = {
    errno.EACCES,
    errno.EPERM,
    errno.EROFS,
    errno.ENOSPC,
    errno.EDQUOT,
    errno.EFBIG,
    errno.EISDIR,
    errno.ENOTDIR,
}


def _refused(path: Path, e: OSError) -> UserError:
    return UserError(f"cannot write {path}: {e.strerror or e}")


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary sibling of `path` to write to; rename it onto `path` on success.

    Works for a file or a directory. On any error (or a signal turned into SystemExit) the
    temporary is removed and whatever was at `path` is left untouched.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise _refused(path, e) from None
    # the suffix stays last: some writers (SB3, numpy) append their own to other names
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    _remove(tmp)
    try:
        yield tmp
        if path.is_dir() and not path.is_symlink():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old)
        else:
            os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            _remove(tmp)
        if isinstance(e, OSError) and e.errno in REFUSALS:
            raise _refused(path, e) from None
        raise


def write_with(path: Path, write: Callable[[Path], Any]) -> Path:
    """Atomically write `path` with `write(tmp)`, e.g. `lambda p: torch.save(obj, p)`."""
    with atomic_path(path) as tmp:
        write(tmp)
    return Path(path)


def write_text(path: Path, text: str) -> Path:
    return write_with(path, lambda p: p.write_text(text))


def write_json(path: Path, obj: Any) -> Path:
    """Atomic JSON write: a reader never sees a half-written file."""
    return write_text(path, json.dumps(obj, indent=2) + "\n")


def save_torch(path: Path, obj: Any) -> Path:
    import torch

    return write_with(path, lambda p: torch.save(obj, p))


def save_npz(path: Path, **arrays) -> Path:
    import numpy as np

    return write_with(path, lambda p: np.savez(p, **arrays))


def file_sha256(path: Path) -> str:
    """The sha256 of a file's bytes, hex (read in 1 MiB chunks)."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_json(path: Path) -> Any:
    """A JSON file dtbench wrote; a damaged one is a one-line UserError naming it."""
    try:
        return json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{path} is damaged: {e}") from None


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)
    elif p.exists() or p.is_symlink():
        p.unlink()
