"""Datasets written whole or not at all (lerobot-psg-record, lerobot-psg-encode).

The writer fills a fresh folder beside the destination; only once everything is written, metadata included, does it
take the destination's place. An error, Ctrl-C or a crashed writer leaves the destination as it was: absent, or the
old dataset when overwriting. (Only a SIGKILL can leave a hidden `.<name>.*.partial` folder beside it, never a
half-written dataset under the name itself.)
"""

from __future__ import annotations

import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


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
    holder = Path(tempfile.mkdtemp(prefix=f".{root.name}.", suffix=".partial", dir=root.parent))
    try:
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
