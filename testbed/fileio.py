"""Atomic file writes (readers see the old file or the whole new one, never a part) and
the cache folder.

The data goes to a temporary name in the target's folder, is flushed and fsynced, and is
renamed over the target (``os.replace``, atomic on POSIX); on any error the temporary
file is removed. Two processes racing to write the same content are both fine.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def write_atomic(path: str | Path, data: bytes | str, mode: int = 0o644) -> None:
    """Write ``data`` (text is UTF-8) to ``path`` atomically, with permissions ``mode``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data.encode("utf-8") if isinstance(data, str) else data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def cache_root() -> Path:
    """Where built artefacts are cached (networks, exported models): ``$TESTBED_CACHE``,
    else ``~/.cache/testbed``."""
    env = os.environ.get("TESTBED_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "testbed"
