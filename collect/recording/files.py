"""Files written whole or not at all: each is written to a hidden temporary beside it, flushed to
disk, then renamed over it (rename(2) is atomic on one filesystem), so a crash or a stopped job
leaves the old file or the new one, never a part. Directories (datasets) have their own staging
(`datasets.build.staged`)."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def temporary_for(path: Path) -> Path:
    """Where `path` is written before it is renamed: hidden, in the same directory, with the same
    extension (a writer such as OpenCV's picks the format by it)."""
    path = Path(path)
    return path.with_name(f".{path.stem}.tmp{path.suffix}")


@contextmanager
def replacing(path: Path) -> Iterator[Path]:
    """`with replacing(path) as tmp:` write the whole file to `tmp`; on success it replaces `path`,
    on an error it is removed and `path` is left as it was."""
    path = Path(path)
    tmp = temporary_for(path)
    try:
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_atomic(path: Path, data: bytes | str) -> None:
    """Replace `path` by `data` (a str is written as UTF-8), whole or not at all."""
    with replacing(path) as tmp:
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
