"""LeRobot windows only the dataset keys a policy of this plugin reads.

LeRobot gives every `observation.*` key of a dataset the policy's `observation_delta_indices`
(`lerobot.datasets.factory.resolve_delta_timestamps`), and each windowed key costs its own query of the HF dataset
per sample: about 10 ms on this 2-core machine, because `datasets` deep-copies the table's features at every
`hf_dataset[key]`. A recording of this plugin carries seven low-dim observation keys besides `observation.state`
(probe targets: velocities, end-effector pose, gripper) and often a second camera, none of which the world model
reads; windowing them made pretraining wait on its data (profiled in docs/scaling.md). A config that names what it
reads, `windowed_keys(ds_meta)`, gets windows for those keys only; the others come back as the current frame, as for
a policy without delta indices. Every other config, and a config that returns None, is left as LeRobot made it.
"""

from __future__ import annotations

import functools


def install() -> None:
    """Wrap LeRobot's resolve_delta_timestamps once (it is looked up as a module global by make_dataset and
    make_train_eval_datasets, so both see the wrapper)."""
    from lerobot.datasets import factory

    if getattr(factory.resolve_delta_timestamps, "_psg_windowed_keys", False):
        return
    original = factory.resolve_delta_timestamps

    @functools.wraps(original)
    def resolve_delta_timestamps(cfg, ds_meta):
        delta_timestamps = original(cfg, ds_meta)
        reads = getattr(cfg, "windowed_keys", None)
        keys = reads(ds_meta) if callable(reads) else None
        if delta_timestamps is None or keys is None:
            return delta_timestamps
        return {k: v for k, v in delta_timestamps.items() if k in keys} or None

    resolve_delta_timestamps._psg_windowed_keys = True
    factory.resolve_delta_timestamps = resolve_delta_timestamps
