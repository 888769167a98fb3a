"""A generated section of docs/results.md between two HTML-comment markers (one home for how the benchmarks' --report
writes it): the text outside the markers is never touched, a missing section is appended under its heading."""

from __future__ import annotations

import os
import platform
import subprocess
import time
from importlib import metadata
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RESULTS_MD = REPO / "docs" / "results.md"


def markers(name: str) -> tuple[str, str]:
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


def write_section(name: str, heading: str, body: str, results_md: Path = RESULTS_MD) -> Path:
    """Replace what lies between `name`'s markers in `results_md` with `body`, or append `heading` and the marked
    body when the markers are not there yet (the file is created if missing)."""
    begin, end = markers(name)
    text = results_md.read_text() if results_md.is_file() else ""
    if (begin in text) != (end in text) or (begin in text and text.index(begin) > text.index(end)):
        raise SystemExit(f"{results_md} has a broken {name} section (one of {begin} / {end} missing or out of "
                         "order); fix the markers by hand, then rerun --report")
    if begin in text:
        text = text[: text.index(begin) + len(begin)] + "\n" + body + "\n" + text[text.index(end):]
    else:
        text += f"\n## {heading}\n\n{begin}\n{body}\n{end}\n"
    results_md.parent.mkdir(parents=True, exist_ok=True)
    results_md.write_text(text)
    return results_md


def git_commit(short: bool = True) -> str:
    """The repository's HEAD commit, with `+dirty` when tracked files differ from it."""
    args = ["git", "-C", str(REPO), "rev-parse", *(["--short"] if short else []), "HEAD"]
    commit = subprocess.run(args, capture_output=True, text=True).stdout.strip() or "unknown"
    dirty = subprocess.run(["git", "-C", str(REPO), "diff", "--quiet", "HEAD", "--"], capture_output=True).returncode
    return commit + ("+dirty" if dirty == 1 else "")


def busy_cores(seconds: float = 1.0) -> float | None:
    """How many cores were busy over the next `seconds` (Linux /proc/stat; None elsewhere). Sampled while the
    benchmark itself runs nothing, it is the other work on the machine (a 1-minute load average still counts the
    benchmark's own stage that just ended)."""
    def jiffies() -> tuple[int, int]:
        fields = [int(x) for x in open("/proc/stat").readline().split()[1:]]
        idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
        return sum(fields) - idle, sum(fields)

    try:
        busy0, total0 = jiffies()
        time.sleep(seconds)
        busy1, total1 = jiffies()
    except (OSError, ValueError, IndexError):
        return None
    return round((busy1 - busy0) / max(total1 - total0, 1) * (os.cpu_count() or 1), 2)


def machine() -> dict:
    """What a benchmark ran on (stored with its results: a run that spans sittings may span machines)."""
    info = {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(), "python": platform.python_version(),
            "load_average_1min": round(os.getloadavg()[0], 2)}
    for pkg in ("torch", "lerobot"):
        try:
            info[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    try:
        gpus = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True,
                              text=True, timeout=30).stdout.strip()
        if gpus:
            info["gpus"] = gpus.splitlines()
    except (OSError, subprocess.TimeoutExpired):
        pass
    return info


def shown(path: Path) -> str:
    """A path as the report prints it: relative to the repository when inside it."""
    try:
        return str(path.relative_to(REPO))
    except ValueError:
        return str(path)
