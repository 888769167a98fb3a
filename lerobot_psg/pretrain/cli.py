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
    if (os.cpu_count() or 1) <= 2:
        defaults["--num_workers"] = "0"  # spawn workers cost more than they bring on a 2-core machine
    return [f"{k}={v}" for k, v in defaults.items() if k not in given]


def main() -> None:
    argv = sys.argv[1:]
    sys.argv = [sys.argv[0], *default_args(argv), *argv]
    from lerobot.scripts.lerobot_train import main as lerobot_train_main

    lerobot_train_main()


if __name__ == "__main__":
    main()
