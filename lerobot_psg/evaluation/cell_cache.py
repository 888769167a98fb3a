"""Finished cells of a long evaluation, kept on disk so that a killed run goes on where it stopped.

A planning run on the CPU is hours of independent cells (one planner trained and run closed loop per encoder, data
fraction and seed; one CEM run per encoder and seed). Each cell seeds itself, so its result does not depend on which
cells ran before it in the same process: a rerun of the same command can load the finished cells and compute only
the rest, and it reports what one uninterrupted run would (up to the wall times, which are measured per cell).

The cache lives in ``<output_dir>/cells/``. Its fingerprint is the command's settings (output_dir aside) and the
identity of every checkpoint it reads (the weight files' sizes and modification times): a rerun with any other
setting, or after an encoder was trained again, starts over. The folder is removed once the full report is written.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
from pathlib import Path
from typing import Any, Callable

from lerobot_psg.evaluation.report import write_json

logger = logging.getLogger(__name__)

FINGERPRINT_FILE = "fingerprint.json"


def checkpoint_identity(spec: str) -> list:
    """(relative path, size, mtime_ns) of the weight files under a checkpoint folder; [] when the spec is no folder
    (random:, pixels:, timm: specs, Hub ids)."""
    root = Path(spec)
    if not root.is_dir():
        return []
    files = sorted(p for p in root.rglob("*.safetensors") if p.is_file())
    return [(str(p.relative_to(root)), p.stat().st_size, p.stat().st_mtime_ns) for p in files]


class CellCache:
    def __init__(self, folder: Path, fingerprint: dict):
        self.folder = Path(folder)
        self.fingerprint = json.loads(json.dumps(fingerprint, sort_keys=True, default=str))
        stamp = self.folder / FINGERPRINT_FILE
        if stamp.exists() and json.loads(stamp.read_text()) != self.fingerprint:
            logger.warning("%s holds cells of another configuration (or of encoders since retrained): starting over",
                           self.folder)
            shutil.rmtree(self.folder)
        self.resumed = sorted(p.stem for p in self.folder.glob("*.json") if p.name != FINGERPRINT_FILE)
        if self.resumed:
            logger.info("resuming: %d finished cells in %s", len(self.resumed), self.folder)
        write_json(stamp, self.fingerprint)

    @staticmethod
    def _file_name(name: str) -> str:
        # Encoder labels hold ':' and '=' (random:cpu, pixels:16); a short hash keeps distinct names distinct.
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", name)
        return f"{safe}-{hashlib.sha1(name.encode()).hexdigest()[:8]}"

    def get_or_run(self, name: str, run: Callable[[], Any]) -> Any:
        """The cell's stored result, else ``run()``'s, stored before it is returned (written whole or not at all)."""
        path = self.folder / f"{self._file_name(name)}.json"
        if path.exists():
            return json.loads(path.read_text())["value"]
        value = run()
        tmp = path.with_suffix(".tmp")
        write_json(tmp, {"cell": name, "value": value})
        os.replace(tmp, path)
        # What is returned is what a resumed run would read back (tuples become lists, numpy scalars floats).
        return json.loads(path.read_text())["value"]

    def clear(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
