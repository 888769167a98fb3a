"""Whole-or-nothing dataset folders: a SIGKILLed writer's staging folder is cleaned up by the next write."""

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from lerobot_psg.staging import WRITER_PID, staged_dir


def test_a_killed_writer_leaves_no_dataset_and_the_next_write_removes_its_partial_folder(tmp_path):
    root = tmp_path / "demos"
    writer = textwrap.dedent(f"""
        import time
        from lerobot_psg.staging import staged_dir
        with staged_dir({str(root)!r}, overwrite=False) as d:
            d.mkdir()
            (d / "half_written").write_text("x")
            print("writing", flush=True)
            time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", writer], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    (killed,) = tmp_path.glob(".demos.*.partial")
    assert int((killed / WRITER_PID).read_text()) == proc.pid
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not root.exists() and killed.is_dir()  # a SIGKILL runs no cleanup

    # A live writer's staging folder (this process's pid) must survive another write to the same name.
    live = tmp_path / ".demos.live.partial"
    live.mkdir()
    (live / WRITER_PID).write_text(str(os.getpid()))
    with staged_dir(root, overwrite=False) as d:
        d.mkdir()
        (d / "complete").write_text("y")
    assert not killed.exists() and live.is_dir()
    assert sorted(p.name for p in root.iterdir()) == ["complete"]
    assert list(tmp_path.glob(".demos.*.partial")) == [live]


def test_an_error_inside_the_block_leaves_the_old_dataset_and_no_partial_folder(tmp_path):
    root = tmp_path / "demos"
    root.mkdir()
    (root / "old").write_text("kept")
    with pytest.raises(RuntimeError, match="boom"):
        with staged_dir(root, overwrite=True) as d:
            d.mkdir()
            raise RuntimeError("boom")
    assert (root / "old").read_text() == "kept" and not list(tmp_path.glob(".demos.*.partial"))
    with pytest.raises(FileExistsError, match="--overwrite"):
        with staged_dir(root, overwrite=False):
            pass
