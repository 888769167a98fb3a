"""The environment examples/aloha_transfer_cube.py gives its stages' CLIs: one OpenMP thread for a CPU run, 8 on an
accelerator, a value the user set kept (examples/setup_env.sh no longer forces one thread, so a `--config gpu` run is
not held to one). No GPU is needed: the function is tested directly, and the driver once with a stand-in CLI."""

import importlib.util
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DRIVER = REPO / "examples" / "aloha_transfer_cube.py"


def driver_module():
    spec = importlib.util.spec_from_file_location("aloha_transfer_cube_driver_env", DRIVER)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def stage_env():
    from lerobot_psg.stage_runner import stage_env

    assert driver_module().stage_env is stage_env  # the driver's stages run in what it returns
    return stage_env


@pytest.mark.parametrize("device,threads", [("cpu", "1"), ("cuda", "8"), ("mps", "8")])
def test_threads_follow_the_device(stage_env, device, threads):
    base = {"PATH": "/usr/bin", "HF_HUB_OFFLINE": "1"}
    env = stage_env(device, base)
    assert env["OMP_NUM_THREADS"] == threads
    assert env["MUJOCO_GL"] == "egl"
    assert env["PATH"] == "/usr/bin" and env["HF_HUB_OFFLINE"] == "1"  # the rest passes through
    assert base == {"PATH": "/usr/bin", "HF_HUB_OFFLINE": "1"}  # the caller's mapping is not changed


@pytest.mark.parametrize("device", ["cpu", "cuda"])
def test_a_value_the_user_set_is_kept(stage_env, device):
    env = stage_env(device, {"OMP_NUM_THREADS": "3", "MUJOCO_GL": "osmesa"})
    assert env["OMP_NUM_THREADS"] == "3" and env["MUJOCO_GL"] == "osmesa"


def test_set_but_empty_counts_as_unset(stage_env):
    assert stage_env("cpu", {"OMP_NUM_THREADS": ""})["OMP_NUM_THREADS"] == "1"
    assert stage_env("cuda", {"OMP_NUM_THREADS": ""})["OMP_NUM_THREADS"] == "8"


def test_the_default_is_os_environ(stage_env, monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setenv("PSG_TEST_MARKER", "x")
    env = stage_env("cuda")
    assert env["PSG_TEST_MARKER"] == "x" and env["OMP_NUM_THREADS"] == "8"
    assert "OMP_NUM_THREADS" not in os.environ  # computed, not set


@pytest.mark.parametrize("device,threads", [("cpu", "1"), ("cuda", "8")])
def test_the_driver_runs_its_first_stage_in_that_environment(tmp_path, device, threads):
    """The driver itself, started as setup_env.sh now leaves it (no OMP_NUM_THREADS), with a stand-in recording CLI
    (PSG_BIN) that prints what it was given and fails, so nothing else runs."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "lerobot-psg-record"
    fake.write_text('#!/bin/sh\necho "stage env: OMP_NUM_THREADS=$OMP_NUM_THREADS MUJOCO_GL=$MUJOCO_GL"\nexit 3\n')
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MUJOCO_GL")}
    env["PSG_BIN"] = str(bin_dir)
    proc = subprocess.run([sys.executable, str(DRIVER), "--device", device, "--out", str(tmp_path / "run")],
                          env=env, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "[record] failed (exit 3)" in proc.stderr, proc.stderr[-2000:]
    assert f"stage env: OMP_NUM_THREADS={threads} MUJOCO_GL=egl" in proc.stdout, proc.stdout[-2000:]


FAKE_EXTRAS = "aloha,test"  # what fake_venv's stamp says it installed; the tests pass it as PSG_EXTRAS


def fake_venv(tmp_path: Path) -> Path:
    """A PSG_VENV for examples/setup_env.sh that is already installed with FAKE_EXTRAS (its stamp is newer than
    pyproject.toml and names them) and whose python only prints the OMP_NUM_THREADS it was started with."""
    venv = tmp_path / "venv"
    (venv / "bin").mkdir(parents=True)
    python = venv / "bin" / "python"
    python.write_text('#!/bin/sh\necho "python started with OMP_NUM_THREADS=${OMP_NUM_THREADS-unset}"\n')
    python.chmod(python.stat().st_mode | stat.S_IXUSR)
    (venv / ".psg_installed").write_text(FAKE_EXTRAS + "\n")
    return venv


@pytest.mark.parametrize("script,user,expected", [
    ("examples/quickstart.sh", None, "unset"),  # the driver decides per device (stage_env)
    ("examples/quickstart.sh", "4", "4"),
    ("tests/run.sh", None, "1"),  # the test suite runs on the CPU
    ("tests/run.sh", "4", "4"),
])
def test_the_scripts_leave_the_thread_count_to_the_driver_and_run_the_tests_on_one(tmp_path, script, user, expected):
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    env["PSG_VENV"] = str(fake_venv(tmp_path))
    env["PSG_EXTRAS"] = FAKE_EXTRAS
    if user is not None:
        env["OMP_NUM_THREADS"] = user
    proc = subprocess.run(["bash", script], env=env, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"python started with OMP_NUM_THREADS={expected}", proc.stdout + proc.stderr


def test_setup_tops_up_a_venv_installed_with_fewer_extras(tmp_path):
    """A venv whose stamp names other extras (an older default without libero) is installed again with the asked
    ones, and the stamp then names them: the next run installs nothing."""
    env = {**os.environ, "PSG_VENV": str(fake_venv(tmp_path)), "PSG_EXTRAS": "aloha,libero,test"}
    setup = ["bash", "-c", "source examples/setup_env.sh"]
    proc = subprocess.run(setup, env=env, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "[setup] installing lerobot_psg[aloha,libero,test]" in proc.stdout, proc.stdout
    assert (Path(env["PSG_VENV"]) / ".psg_installed").read_text().strip() == "aloha,libero,test"
    again = subprocess.run(setup, env=env, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert again.returncode == 0 and "[setup] installing" not in again.stdout, again.stdout


def test_a_stage_is_reused_only_by_the_command_that_made_it(tmp_path):
    """same_command_as_before: the first command is kept beside the output; the same one again (or with other
    --steps) passes, another is refused naming the flags that differ, and the kept command stays the first."""
    from lerobot_psg.stage_runner import same_command_as_before

    out = tmp_path / "policy"
    first = ["lerobot-train", "--policy.readout.type=cls_pixels", "--steps=10"]
    same_command_as_before("train", first, out)
    kept = tmp_path / "policy.cmd.json"
    assert kept.is_file()
    same_command_as_before("train", first, out)
    same_command_as_before("train", ["lerobot-train", "--policy.readout.type=cls_pixels", "--steps=99"], out)
    with pytest.raises(SystemExit, match=r"\[train\] .*policy was made by another command: it had "
                                         r"--policy.readout.type=cls_pixels; this one has --policy.readout.type=cls\b"):
        same_command_as_before("train", ["lerobot-train", "--policy.readout.type=cls", "--steps=10"], out)
    assert "cls_pixels" in kept.read_text()
    with pytest.raises(SystemExit, match="it had lerobot-train; this one has lerobot-eval.*another --out"):
        same_command_as_before("train", ["lerobot-eval", "--policy.readout.type=cls_pixels"], out)


def test_the_driver_refuses_a_rerun_with_other_settings_on_the_same_out(tmp_path):
    """The driver with a stand-in recording CLI that fails: a rerun on the same --out with another --episodes is
    refused before the recorder runs (it would have gone on from the first recording's episodes)."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "lerobot-psg-record"
    fake.write_text('#!/bin/sh\necho "recorder ran"\nexit 3\n')
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    env = {**os.environ, "PSG_BIN": str(bin_dir)}
    base = [sys.executable, str(DRIVER), "--out", str(tmp_path / "run")]
    first = subprocess.run(base + ["--episodes", "4"], env=env, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert "[record] failed (exit 3)" in first.stderr, first.stderr[-2000:]
    again = subprocess.run(base + ["--episodes", "5"], env=env, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert again.returncode != 0 and "recorder ran" not in again.stdout
    assert "--num_episodes=4; this one has --num_episodes=5" in again.stderr, again.stderr[-2000:]
