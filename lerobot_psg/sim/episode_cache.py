"""The generated episodes of a recording that has not finished, kept so that `--resume` continues it.

A recording is written whole or not at all (lerobot_psg.staging), which for a long one would lose hours to a killed
session: the stock renderer's 480x640 frames take about a minute an episode on a CPU. So every generated episode is
also kept, one file per demo seed, in ``<root>.episodes/`` beside the destination, together with the settings that
generated it. Rerunning the same command with ``--resume`` loads those episodes instead of generating them again;
the folder is removed once the dataset is complete. An episode that crashed is not kept (it is tried again).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_psg.staging import write_atomic

SETTINGS_FILE = "settings.json"


def cache_dir_for(root: Path) -> Path:
    root = Path(root)
    return root.with_name(root.name + ".episodes")


def _plain(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


class EpisodeCache:
    """One ``seed_NNNN.json`` per finished episode (its success, reward, ...) and, when it has frames, a
    ``seed_NNNN.npz`` beside it. The json is written last, so its presence means the episode is complete."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    @classmethod
    def open(cls, root: Path, settings: dict, resume: bool) -> EpisodeCache:
        """Checked before any work is done: an unfinished recording at `root` is continued only with `resume`,
        and only with the settings that generated it."""
        folder = cache_dir_for(root)
        settings = json.loads(json.dumps(settings))  # tuples -> lists, as they read back
        saved = folder / SETTINGS_FILE
        if folder.exists():
            if not resume:
                n = len(list(folder.glob("seed_*.json")))
                raise FileExistsError(
                    f"{folder} holds {n} episode(s) of an unfinished recording of {root}; rerun the same command "
                    f"with --resume to continue it, or delete {folder} to start over")
            if not saved.is_file():
                raise FileExistsError(f"{folder} has no {SETTINGS_FILE}, so it is not a recording's episodes; delete "
                                      "it or choose another --root")
            old = json.loads(saved.read_text())
            differ = sorted(k for k in old.keys() | settings.keys() if old.get(k) != settings.get(k))
            if differ:
                said = ", ".join(f"{k}: {old.get(k)!r} then, {settings.get(k)!r} now" for k in differ)
                raise ValueError(f"--resume: the unfinished recording in {folder} was made with other settings "
                                 f"({said}); rerun with its settings, or delete {folder} to start over")
        else:
            folder.mkdir(parents=True)
            write_atomic(saved, json.dumps(settings, indent=2).encode())
        return cls(folder)

    def _stem(self, seed: int) -> Path:
        return self.folder / f"seed_{seed:04d}"

    def __contains__(self, seed: int) -> bool:
        return self._stem(seed).with_suffix(".json").is_file()

    def save(self, seed: int, episode: dict) -> None:
        if "error" in episode:  # a crash may not happen again: it is retried on resume
            return
        stem = self._stem(seed)
        info = {k: _plain(v) for k, v in episode.items() if k != "frames"}
        info["has_frames"] = "frames" in episode
        if "frames" in episode:
            tmp = self.folder / f"{stem.name}.tmp.npz"
            np.savez(tmp, **{k: np.asarray(v) for k, v in episode["frames"].items()})
            os.replace(tmp, stem.with_suffix(".npz"))
        write_atomic(stem.with_suffix(".json"), json.dumps(info).encode())

    def load(self, seed: int) -> dict:
        stem = self._stem(seed)
        info = json.loads(stem.with_suffix(".json").read_text())
        if info.pop("has_frames"):
            with np.load(stem.with_suffix(".npz")) as z:
                info["frames"] = {k: z[k] for k in z.files}
        return info

    def discard(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
