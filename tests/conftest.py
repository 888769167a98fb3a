"""Shared fixtures. Tests run single-threaded: on 2 shared cores two OpenMP threads made steps 20-50x slower."""

import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)
sys.path.insert(0, str(Path(__file__).parent))

from lerobot_psg.evaluation.planar_arm_data import make_synthetic_dataset  # noqa: E402

BIN = Path(sys.executable).parent


def cli(name: str) -> str:
    """A console script of this environment (the plugin must be installed where LeRobot's CLIs live)."""
    return str(BIN / name)


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data") / "synthetic_arm"
    make_synthetic_dataset(root, num_episodes=4, length=40)
    return root


@pytest.fixture(scope="session")
def synthetic_dataset_no_state(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data") / "synthetic_arm_no_state"
    make_synthetic_dataset(root, num_episodes=2, length=30, with_state=False, repo_id="local/no_state")
    return root
