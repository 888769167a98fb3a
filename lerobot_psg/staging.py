"""Datasets written whole or not at all (lerobot-psg-record, lerobot-psg-encode).

The writer fills a fresh folder beside the destination; only once everything is written, metadata included, does it
take the destination's place. An error, Ctrl-C or a crashed writer leaves the destination as it was: absent, or the
old dataset when overwriting. Only a SIGKILL can leave the hidden `.<name>.*.partial` folder beside it (never a
half-written dataset under the name itself); the next write to the same name removes such a folder once the process
that made it is gone.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

logger = logging.getLogger(__name__)

WRITER_PID = "writer.pid"  # in the staging folder: the process writing it
# A folder without a pid file this young may be one whose writer has not written its pid yet.
_PID_GRACE_S = 60.0


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write a file whole or not at all: a reader never sees it half-written (the temporary name is per process, so
    two writers of one file never share it)."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    os.replace(tmp, path)


def refuse_existing(root: Path, overwrite: bool) -> None:
    """Checked before any work is done, and again when the staged folder is made."""
    if Path(root).exists() and not overwrite:
        raise FileExistsError(f"{root} exists; pass overwrite=True (--overwrite) to replace it")


@contextmanager
def staged_dir(root: Path, overwrite: bool) -> Iterator[Path]:
    """Yield a path (not yet existing) to write the dataset to; it becomes `root` when the block ends normally."""
    root = Path(root)
    refuse_existing(root, overwrite)
    root.parent.mkdir(parents=True, exist_ok=True)
    remove_abandoned_partials(root)
    holder = Path(tempfile.mkdtemp(prefix=f".{root.name}.", suffix=".partial", dir=root.parent))
    try:
        (holder / WRITER_PID).write_text(str(os.getpid()))
        staged = holder / root.name
        yield staged
        if not staged.is_dir():
            raise RuntimeError(f"nothing was written to {staged}")
        if root.is_dir():  # overwrite: the old dataset goes only now that the new one is complete
            shutil.rmtree(root)
        elif root.exists():
            root.unlink()
        staged.rename(root)
    finally:
        shutil.rmtree(holder, ignore_errors=True)


def remove_abandoned_partials(root: Path) -> list[Path]:
    """Remove the staging folders of `root` whose writer no longer runs (killed by SIGKILL); keep live writers'."""
    removed = []
    for holder in Path(root).parent.glob(f".{Path(root).name}.*.partial"):
        if holder.is_dir() and not _writer_alive(holder):
            shutil.rmtree(holder, ignore_errors=True)
            logger.warning("removed %s, left by a writer that was killed before it finished", holder)
            removed.append(holder)
    return removed


def _writer_alive(holder: Path) -> bool:
    try:
        pid = int((holder / WRITER_PID).read_text())
    except (OSError, ValueError):
        return time.time() - holder.stat().st_mtime < _PID_GRACE_S
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True
