"""`lerobot-psg-pretrain`: LeRobot's own `lerobot-train` with the pretraining stage's defaults filled in.

    lerobot-psg-pretrain --dataset.repo_id=local/aloha_transfer_cube --dataset.root=data/tc --policy.variant=psg

is `lerobot-train --policy.type=psg_world_model --policy.push_to_hub=false ...`; any flag given wins over a
default. There is no second training loop here.
"""

from __future__ import annotations

import os
import sys


def default_args(argv: list[str]) -> list[str]:
    given = {a.split("=", 1)[0] for a in argv if a.startswith("--")}
    if "--resume" in given or "--config_path" in given or "--policy.path" in given:
        return []  # the saved train_config.json already says everything
    defaults = {"--policy.type": "psg_world_model", "--policy.push_to_hub": "false"}
    if _streaming(argv):
        defaults["--num_workers"] = "1"  # LeRobot streams as many shards as workers: 0 workers read nothing
    elif (os.cpu_count() or 1) <= 2:
        defaults["--num_workers"] = "0"  # spawn workers cost more than they bring on a 2-core machine
    return [f"{k}={v}" for k, v in defaults.items() if k not in given]


def _value(argv: list[str], flag: str) -> str | None:
    values = [a.split("=", 1)[1] for a in argv if a.startswith(flag + "=")]
    return values[-1] if values else None


def _streaming(argv: list[str]) -> bool:
    return (_value(argv, "--dataset.streaming") or "false").lower() in ("true", "1", "yes")


STREAMING_NEEDS_A_WORKER = (
    "--dataset.streaming=true needs --num_workers=1 or more: LeRobot 0.6.1 splits a streaming dataset into "
    "num_workers shards (lerobot/datasets/factory.py passes max_num_shards=cfg.num_workers), so with 0 workers it "
    "yields no frame at all and lerobot-train stops at its first batch ('Batch does not contain any data'). "
    "Leave --num_workers out (this command then uses 1) or pass --num_workers=1.")


def check_args(argv: list[str]) -> str | None:
    """A message for flag combinations that cannot work, before LeRobot builds anything; None when fine."""
    workers = _value(argv, "--num_workers")
    if _streaming(argv) and workers is not None and workers.strip().isdigit() and int(workers) == 0:
        return STREAMING_NEEDS_A_WORKER
    return None


def main() -> None:
    argv = sys.argv[1:]
    problem = check_args(argv)
    if problem:
        sys.exit(f"lerobot-psg-pretrain: {problem}")
    sys.argv = [sys.argv[0], *default_args(argv), *argv]
    from lerobot.scripts.lerobot_train import main as lerobot_train_main

    lerobot_train_main()


if __name__ == "__main__":
    main()
