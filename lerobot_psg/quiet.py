"""One line instead of a page: the messages a user sees on every clean run that the plugin can shorten.

LeRobot tries torchcodec first and, where it cannot load (it needs a system FFmpeg 4-8), logs torchcodec's whole
loading traceback before falling back to pyav, at every CLI start. The fallback works; the page of tracebacks reads
like a crash. `LEROBOT_PSG_VERBOSE=1` keeps the original message.
"""

from __future__ import annotations

import logging
import os

TORCHCODEC_FALLBACK = (
    "torchcodec cannot load here (it needs a system FFmpeg, versions 4-8), so LeRobot decodes video with pyav. "
    "This is harmless. To use torchcodec, install FFmpeg (Debian/Ubuntu: apt-get install ffmpeg). "
    "LEROBOT_PSG_VERBOSE=1 shows the full error.")


class _ShortTorchcodecFallback(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        if "'torchcodec' is installed but cannot be loaded" in str(record.msg):
            record.msg, record.args = TORCHCODEC_FALLBACK, ()
        return True


def install() -> None:
    if os.environ.get("LEROBOT_PSG_VERBOSE"):
        return
    logger = logging.getLogger("lerobot.utils.import_utils")
    if not any(isinstance(f, _ShortTorchcodecFallback) for f in logger.filters):
        logger.addFilter(_ShortTorchcodecFallback())
