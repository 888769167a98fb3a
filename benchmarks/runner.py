"""What the long resumable benchmarks (study.py, policy_vs_act.py) share, written once: an experiment is a list of
units (a study's stages, a comparison's runs), each named, and a driver that runs the units not yet finished.

- RecordStore: one small JSON per finished unit, named by it (`<folder>/<name>.json`), written whole or not at all.
- StageLog: `<records>/invocations.jsonl` (one line per invocation) and `<records>/stage_log.jsonl` (one line per
  unit per invocation: what it did with the unit, and how long a run of it took).
- unit_lock: two invocations on one output folder never run a unit at once; the second skips it as busy.
- Sitting: `--hours`, the length of this sitting, and whether a unit of an expected duration still fits in it.

The report writer they share is results_section.py.
"""

from __future__ import annotations

import json
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from results_section import git_commit, machine

from lerobot_psg.staging import write_atomic


def read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):  # missing, or cut short by a kill
        return None


class RecordStore:
    """One JSON file per unit in `folder`, at `layout` with the unit's name in it (`{name}.json`: a name with
    slashes is a path below the folder; `{name}/result.json`: one folder per unit). A record is written whole or
    not at all (write_atomic), so a reader never sees one half-written, and the writer's temporary file
    (`<file>.<pid>.tmp`) never matches a record's name. Without a folder (None) there are no records."""

    def __init__(self, folder: Path | None, layout: str = "{name}.json", indent: int = 1, end: str = "\n"):
        self.folder, self.layout, self.indent, self.end = folder, layout, indent, end

    def path(self, name: str) -> Path:
        return self.folder / self.layout.format(name=name)

    def read(self, name: str) -> dict | None:
        """The unit's record; None when there is none (or no folder)."""
        return read_json(self.path(name)) if self.folder else None

    def write(self, name: str, record: dict) -> Path | None:
        if self.folder is None:
            return None
        path = self.path(name)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, json.dumps(record, indent=self.indent) + self.end)
        return path

    def names(self, pattern: str = "*") -> dict[str, Path]:
        """The records whose name matches the glob `pattern`: name -> file, sorted by file."""
        if not self.folder:
            return {}
        head, tail = self.layout.split("{name}")
        found = {}
        for path in sorted(self.folder.glob(self.layout.format(name=pattern))):
            relative = str(path.relative_to(self.folder))
            found[relative[len(head):len(relative) - len(tail)]] = path
        return found


def new_invocation(**fields) -> dict:
    """invocations.jsonl's line for this invocation: its id (the time and the process), `fields` (a study's
    preset), its command line, the code it runs (the commit, `+dirty` with uncommitted changes) and the machine."""
    return {"id": f"{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}", **fields, "argv": sys.argv,
            "commit": git_commit(), "machine": machine(), "started": time.strftime("%Y-%m-%d %H:%M:%S")}


class StageLog:
    """<records>/stage_log.jsonl: one line per unit (a stage, a run) per invocation (ran, resumed, skipped,
    waiting, failed, interrupted (stopped by Ctrl-C or SIGTERM, with the seconds it had), busy (run by another
    invocation at that moment), not needed (what reads it is recorded); with --hours also deferred and stopped);
    <records>/invocations.jsonl: one line per invocation."""

    def __init__(self, records: Path, invocation: dict, out: Path | None = None):
        self.path = records / "stage_log.jsonl"
        self.invocation = invocation["id"]
        self.commit = invocation["commit"]  # the code this invocation runs: its stages' records name it
        records.mkdir(parents=True, exist_ok=True)
        if out is not None:
            adopt_logs(out, records)
        with open(records / "invocations.jsonl", "a") as f:
            f.write(json.dumps(invocation) + "\n")

    def write(self, unit, status: str, seconds: float | None = None, note: str = "") -> None:
        """`unit`: its name, or a stage (anything with an `id`)."""
        entry = {"invocation": self.invocation, "stage": getattr(unit, "id", unit), "status": status,
                 "at": time.strftime("%Y-%m-%dT%H:%M:%S")}
        if seconds is not None:
            entry["seconds"] = round(seconds, 1)
        if note:
            entry["note"] = note
        with open(self.path, "a") as f:
            f.write(json.dumps(entry) + "\n")


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []


def read_stage_log(records: Path) -> list[dict]:
    return read_jsonl(records / "stage_log.jsonl")


def read_invocations(records: Path) -> list[dict]:
    return read_jsonl(records / "invocations.jsonl")


def adopt_logs(out: Path, records: Path) -> None:
    """Logs an older driver wrote under --out move to the records (appended, then the old file renamed)."""
    for name in ("invocations.jsonl", "stage_log.jsonl"):
        old = out / name
        if old.is_file() and old.resolve() != (records / name).resolve():
            with open(records / name, "a") as f:
                f.write(old.read_text())
            old.rename(old.with_suffix(".jsonl.adopted"))


@contextmanager
def unit_lock(folder: Path, name: str):
    """Yields whether this invocation holds the unit `name` (its lock file `<folder>/<name>.lock`): two invocations
    on one output folder (the main run and one with --stages, say) never run a unit at once. The OS releases the
    lock when its process ends, however it ends."""
    import fcntl

    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / f"{name}.lock", "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        yield True


class Sitting:
    """`--hours`: the length of this sitting, from its start (None: no limit). A unit that starts over when it is
    stopped should start only if its expected time still fits (`fits`); past the deadline (`used`) nothing
    should."""

    def __init__(self, hours: float | None, prefix: str = "", start: float | None = None):
        self.hours, self.prefix = hours, prefix  # prefix: the driver's, before what it prints ("[study] ")
        self.deadline = (time.time() if start is None else start) + hours * 3600 if hours else None

    @classmethod
    def until(cls, deadline: float | None, prefix: str = "") -> Sitting:
        sitting = cls(None, prefix)
        sitting.deadline = deadline
        return sitting

    def left(self) -> float | None:
        return None if self.deadline is None else self.deadline - time.time()

    def used(self) -> bool:
        return self.deadline is not None and self.left() <= 0

    def fits(self, name: str, need: float | None, why: str, log: StageLog | None = None) -> bool:
        """Whether unit `name`, expected to take `need` seconds (None: not known yet), still fits: always without
        --hours; else while time is left and its expected time (when known) is within it. A unit that does not fit
        is left for the next sitting, said so (`why`: what makes waiting for it better than starting it) and, with a
        log, logged as deferred."""
        left = self.left()
        if left is None or left > 0 and (need is None or need <= left):
            return True
        print(f"{self.prefix}{name}: expected {'?' if need is None else f'{need / 60:.0f}'} min, "
              f"{max(left, 0) / 60:.0f} min left in this sitting: left for the next ({why})", flush=True)
        if log is not None:
            log.write(name, "deferred", note=f"expected {'?' if need is None else f'{need:.0f}'} s, "
                                             f"{max(left, 0):.0f} s left")
        return False
