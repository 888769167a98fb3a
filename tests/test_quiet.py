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
