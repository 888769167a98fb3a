"""The layout of a `lerobot-psg-encode` dataset, shared by its writer (`encoded_dataset.py`) and its readers (the
policy, `preloaded.py`): per camera `observation.images.<cam>`, the encoder's outputs as `observation.encoded.<cam>`
(`encoded_key`: "image" in a camera's name spelled "im_age"), and `meta/psg_encoded.json` (the encoder, the readout
and each camera's image shape)."""

from __future__ import annotations

import json
from pathlib import Path

ENCODED_PREFIX = "observation.encoded."
ENCODED_META = Path("meta") / "psg_encoded.json"
IMAGE_PREFIX = "observation.images."


# LeRobot 0.6.1 checks the statistics of every feature whose key contains "image" as an image's (shape (3, 1, 1):
# compute_stats._validate_stat_value tests the substring), and refuses an encoder output's. So an encoded key never
# contains it: a camera named as LeRobot's LIBERO cameras are ("image", "image2") is spelled "im_age" there
# (observation.encoded.im_age2), and read back the same way.
_IMAGE, _SPELLED = "image", "im_age"


def encoded_key(camera_key: str) -> str:
    name = camera_key.removeprefix(IMAGE_PREFIX)
    if _SPELLED in name:
        raise ValueError(f"camera {camera_key!r}: an encoded dataset spells 'image' as {_SPELLED!r} in its keys, so "
                         f"a camera name holding {_SPELLED!r} cannot be told apart; rename the camera")
    return ENCODED_PREFIX + name.replace(_IMAGE, _SPELLED)


def camera_key(encoded: str) -> str:
    return IMAGE_PREFIX + encoded.removeprefix(ENCODED_PREFIX).replace(_SPELLED, _IMAGE)


def read_encoded_meta(root) -> dict:
    """meta/psg_encoded.json of an encoded dataset, or {} for any other dataset."""
    if root is None:
        return {}
    path = Path(root) / ENCODED_META
    return json.loads(path.read_text()) if path.is_file() else {}


def chw(feature: dict) -> tuple[int, int, int]:
    """A LeRobot image feature's (C, H, W); datasets store (H, W, C) with names [height, width, channels]."""
    names = feature.get("names") or []
    if len(names) == 3 and names[2] in ("channel", "channels"):
        h, w, c = feature["shape"]
    else:
        c, h, w = feature["shape"]
    return int(c), int(h), int(w)
