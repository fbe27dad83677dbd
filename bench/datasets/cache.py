"""The cache folder (``$BENCH_CACHE``) and the content digests of data files.

Rendered data, training labels and checkpoints live under :func:`cache_dir`;
:func:`file_digests` identifies a dataset's images by content, with the digests
cached there by file stamp.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path


def cache_dir() -> Path:
    """``$BENCH_CACHE`` or ``~/.cache/matchbench``: rendered data, labels, checkpoints."""
    return Path(os.environ.get("BENCH_CACHE") or Path.home() / ".cache" / "matchbench")


DIGEST_CACHE = "file-digests.json"
_digests: dict[str, list] | None = None  # this process's copy of the digest cache


def file_digests(paths: Iterable[str | os.PathLike]) -> dict[str, str]:
    """SHA-1 of each file's content, by path: what identifies a dataset's images.

    Reading every image on every run would cost more than some runs, so a digest is
    cached (``$BENCH_CACHE/file-digests.json``) under the file's path, size,
    modification time, inode and status-change time, and recomputed when any of them
    differs. The status-change time (``st_ctime``) moves on every write and no tool
    can set it back, so a file rewritten with the same size and a restored mtime is
    hashed again. A missing file raises :class:`FileNotFoundError`.
    """
    global _digests
    if _digests is None:
        _digests = _read_digest_cache()
    out, changed = {}, False
    for path in paths:
        key = str(Path(path).resolve())
        st = os.stat(key)
        stamp = [st.st_size, st.st_mtime_ns, st.st_ino, st.st_ctime_ns]
        cached = _digests.get(key)
        if cached is None or cached[:4] != stamp:
            import hashlib

            digest = hashlib.sha1()
            with open(key, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    digest.update(block)
            _digests[key] = cached = [*stamp, digest.hexdigest()]
            changed = True
        out[str(path)] = cached[4]
    if changed:
        _write_digest_cache(_digests)
    return out


def _read_digest_cache() -> dict[str, list]:
    import json

    try:
        data = json.loads((cache_dir() / DIGEST_CACHE).read_text())
    except (OSError, ValueError):  # none yet, or torn: it is only a cache
        return {}
    return {k: v for k, v in data.items() if isinstance(v, list) and len(v) == 5} if isinstance(data, dict) else {}


def _write_digest_cache(digests: dict[str, list]) -> None:
    import json

    from bench.store import atomic_write

    try:
        atomic_write(cache_dir() / DIGEST_CACHE, json.dumps(digests, separators=(",", ":")))
    except OSError:  # a read-only cache folder: digests are recomputed next time
        pass
