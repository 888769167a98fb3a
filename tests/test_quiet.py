"""The plugin shortens LeRobot's torchcodec fallback warning (a page of tracebacks on machines without FFmpeg)."""

import logging

import lerobot_psg  # noqa: F401  (installs the filter, as plugin discovery does)
from lerobot_psg.quiet import TORCHCODEC_FALLBACK


def test_the_torchcodec_fallback_is_one_actionable_line(caplog):
    logger = logging.getLogger("lerobot.utils.import_utils")
    page = "Could not load libtorchcodec.\nTraceback (most recent call last): ...\n'torchcodec' is installed but " \
           "cannot be loaded (see the error above). Falling back to 'pyav' as a default decoder."
    with caplog.at_level(logging.WARNING, logger=logger.name):
        logger.warning(page)
        logger.warning("something else")
    assert [r.getMessage() for r in caplog.records] == [TORCHCODEC_FALLBACK, "something else"]
    assert "apt-get install ffmpeg" in TORCHCODEC_FALLBACK


def test_two_sims_in_one_process_exit_without_egl_tracebacks(tmp_path):
    """dm_control (ALOHA) and mujoco.Renderer (OGBench) share one EGL display; mujoco terminates it at exit. Every
    context the sims made is freed before that, so no `Exception ignored ... EGLError` page follows a clean run."""
    import os
    import subprocess
    import sys

    script = tmp_path / "two_sims.py"
    script.write_text(
        "from lerobot_psg.sim.aloha import FastAlohaEnv\n"
        "env = FastAlohaEnv('transfer_cube', cameras=('top',), image_size=(32, 32))\n"
        "env.reset(seed=0)\n"
        "from lerobot_psg.sim.ogbench_cube import record_episode\n"
        "record_episode('play', 0, image_hw=(32, 32), episode_length=5)\n"
        "print('rendered both')\n")
    env = {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0 and "rendered both" in res.stdout, res.stderr[-3000:]
    assert "Exception ignored" not in res.stderr and "EGLError" not in res.stderr, res.stderr[-3000:]
