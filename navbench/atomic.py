"""One way to write a file so that nothing half-written is ever seen: the store, the datasets, the truth cache and
the figures all go through :func:`write_atomically`."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["write_atomically"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomically(path: str | Path, write: Callable[[str], object], *, suffix: str = ".tmp") -> Path:
    """Call ``write(tmp)`` on a temporary file in ``path``'s folder (created), then rename it onto ``path``.

    The rename within one folder is atomic: a reader sees the old file or the new one, never a partial one, and a
    failed or interrupted ``write`` leaves ``path`` as it was (the temporary file is removed). ``suffix``: the
    temporary file's (``numpy.savez`` appends ``.npz`` to a name without it). The file gets the permissions
    ``open()`` would give (``mkstemp`` makes 0600). Returns ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
