"""Pieces every evaluation CLI shares: the environment they run in and the comma-separated encoder list."""

from __future__ import annotations

import logging
import os
import sys

import torch


def setup(seed: int, threads: int | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    torch.manual_seed(seed)
    if threads is None and os.environ.get("OMP_NUM_THREADS"):
        threads = int(os.environ["OMP_NUM_THREADS"])
    if threads:
        torch.set_num_threads(threads)


def split_list(value: str) -> list[str]:
    return [v.strip() for v in value.split(",") if v.strip()]


def parse_floats(value: str) -> list[float]:
    return [float(v) for v in split_list(value)]


def parse_ints(value: str) -> list[int]:
    return [int(v) for v in split_list(value)]


def run_main(fn, config_class) -> None:
    """Parse the draccus config and run; user errors print as one line (with the fix) instead of a traceback."""
    import draccus

    cfg = draccus.parse(config_class=config_class)
    try:
        fn(cfg)
    except (ValueError, KeyError, FileNotFoundError, IndexError) as e:
        if os.environ.get("LEROBOT_PSG_TRACEBACK"):
            raise
        msg = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
        print(f"error: {msg}", file=sys.stderr)
        sys.exit(2)
