"""Never score an encoder on episodes it was pretrained on, and read it on the camera and stride it was trained for.

A psg encoder's state head has regressed the very quantities a probe asks for, on its training episodes; probing
those episodes measures memorization, and it favours psg over lewm by construction. Every evaluation command
therefore reads, for each compared checkpoint, the dataset and episodes it was pretrained on (its
`train_config.json`: `dataset.repo_id` / `root`, `dataset.episodes`, and LeRobot's `dataset.eval_split`, which holds
out the last episodes of each task) and tests only on episodes that no compared encoder saw.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from lerobot_psg.evaluation.split import split_episodes

logger = logging.getLogger(__name__)

HOLD_OUT_FIX = ("Hold episodes out when pretraining (lerobot-train ... --dataset.eval_split=0.2 keeps the last 20% "
                "of each task's episodes out, or --dataset.episodes=[...]), or evaluate on a dataset the encoders "
                "were not trained on. --allow_trained_episodes=true evaluates anyway and says so in the report.")


@dataclass
class EpisodeSplit:
    train: np.ndarray  # episodes the probe / planner may fit on
    test: np.ndarray  # episodes it is scored on
    leak_check: str  # how the split was chosen, written into the report


def trained_episodes(training_dataset: dict | None, root: Path, repo_id: str) -> np.ndarray | None:
    """The episodes of the dataset at `root` that a checkpoint was pretrained on: None when it was trained on
    another dataset, or says nothing about its data."""
    if not training_dataset or not _same_dataset(training_dataset, root, repo_id):
        return None
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id, root=root)
    episodes = training_dataset.get("episodes")
    episodes = list(range(meta.total_episodes)) if episodes is None else [int(e) for e in episodes]
    split = float(training_dataset.get("eval_split") or 0.0)
    if split > 0:  # what LeRobot's make_train_eval_datasets trained on
        episodes = eval_split_episodes(episodes, split, tasks_of(meta))[0]
    return np.asarray(sorted(episodes), dtype=np.int64)


def _same_dataset(training_dataset: dict, root: Path, repo_id: str) -> bool:
    trained_root = training_dataset.get("root")
    if trained_root:
        p = Path(trained_root).expanduser()
        if p.exists():
            return p.resolve() == Path(root).resolve()
        # A relative root from another working directory: match on the trailing path.
        return Path(root).resolve().as_posix().endswith(p.as_posix().lstrip("./"))
    return training_dataset.get("repo_id") == repo_id


def eval_split_episodes(episode_ids, test_fraction: float, tasks: dict[int, str] | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """(train_ids, test_ids) as LeRobot's --dataset.eval_split splits them (lerobot.datasets.factory.
    make_train_eval_datasets): per task, the last ceil(n_task x test_fraction) of its episodes. `tasks`: episode ->
    its first task (None: one task)."""
    ids = np.unique(np.asarray(episode_ids))
    by_task: dict[str, list[int]] = {}
    for e in ids:
        by_task.setdefault((tasks or {}).get(int(e), ""), []).append(int(e))
    test = [e for eps in by_task.values() for e in eps[len(eps) - math.ceil(len(eps) * test_fraction):]]
    train = np.setdiff1d(ids, test)
    if len(train) == 0 or not test:
        raise ValueError(f"--test_fraction={test_fraction} leaves no train or no test episode of {len(ids)} "
                         f"({len(by_task)} task(s)); record more episodes per task")
    return train, np.sort(np.asarray(test, dtype=ids.dtype))


def tasks_of(meta) -> dict[int, str]:
    """Each episode's first task, from a LeRobotDatasetMetadata (what LeRobot's eval_split groups by)."""
    return {int(i): (t[0] if len(t) else "") for i, t in zip(meta.episodes["episode_index"], meta.episodes["tasks"])}


def episode_tasks(root, repo_id: str) -> dict[int, str]:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    return tasks_of(LeRobotDatasetMetadata(repo_id, root=root))


def held_out_split(encoders, table, repo_id: str, test_fraction: float, seed: int,
                   allow_trained_episodes: bool = False, last: bool = False) -> EpisodeSplit:
    """Train / test episodes for comparing `encoders` on `table`. When some encoder was pretrained on this
    dataset, the test episodes are exactly those that no compared encoder saw (the rest fit the probe). Otherwise a
    seeded split, or with `last` the episodes LeRobot's --dataset.eval_split holds out of a pretraining (per task,
    the last ceil(n_task x test_fraction)), so a run without encoders (the planning oracles) tests on the episodes
    that encoders pretrained that way will be tested on."""
    ids = table.episode_ids()
    seen: dict[str, np.ndarray] = {}
    unknown = []
    for enc in encoders:
        facts = getattr(enc, "facts", None)
        if facts is None:
            continue
        if facts.training_dataset is None:
            unknown.append(enc.label)
            continue
        eps = trained_episodes(facts.training_dataset, table.root, repo_id)
        if eps is not None:
            seen[enc.label] = np.intersect1d(eps, ids)
    if unknown:
        logger.warning("encoder(s) %s do not say what they were trained on (no train_config.json): episodes they "
                       "saw cannot be excluded", unknown)
    if not seen or not any(len(v) for v in seen.values()):
        if last:
            train, test = eval_split_episodes(ids, test_fraction, episode_tasks(table.root, repo_id))
            how = f"the {len(test)} episodes --dataset.eval_split={test_fraction:g} holds out (per task, the last)"
        else:
            train, test = split_episodes(ids, test_fraction, seed)
            how = "seeded episode split"
        return EpisodeSplit(train, test, f"no compared encoder was pretrained on this dataset: {how}"
                            + (f" (unknown training data: {unknown})" if unknown else ""))
    union = np.unique(np.concatenate(list(seen.values())))
    unseen = np.setdiff1d(ids, union)
    # Counted among the episodes read (the probe reads its fit episodes too), not among the test episodes.
    summary = f"of the {len(ids)} episodes read, pretrained on by " + ", ".join(f"{k}: {len(v)}"
                                                                             for k, v in seen.items())
    if allow_trained_episodes:
        train, test = split_episodes(ids, test_fraction, seed)
        n_leak = len(np.intersect1d(test, union))
        return EpisodeSplit(train, test, f"OVERRIDDEN (--allow_trained_episodes): {n_leak} of {len(test)} test "
                                         f"episodes were pretraining episodes ({summary})")
    if len(unseen) == 0:
        raise ValueError(f"every episode of {table.root} that is evaluated was used to pretrain the compared "
                         f"encoders ({summary}); scoring them measures memorization. "
                         + HOLD_OUT_FIX)
    train = np.setdiff1d(ids, unseen)
    if len(train) == 0:
        train, unseen = split_episodes(unseen, test_fraction, seed)
    return EpisodeSplit(train, unseen, f"test = the {len(unseen)} episodes no compared encoder was pretrained on "
                                       f"({summary})")


def resolve_camera(table, encoders, explicit: str | None):
    """The table read on the camera the checkpoints were pretrained on (an explicit --dataset.camera_key wins)."""
    if explicit is not None:
        return table
    cams = sorted({e.facts.camera_key for e in encoders if getattr(e, "facts", None) and e.facts.camera_key})
    if not cams:
        return table
    if len(cams) > 1:
        raise ValueError(f"the compared encoders were pretrained on different cameras {cams}; pick the view to "
                         "evaluate with --dataset.camera_key=<camera>")
    available = [k for k, f in table.features.items() if f["dtype"] in ("image", "video")]
    if cams[0] not in available:
        raise ValueError(f"the encoders were pretrained on camera {cams[0]!r}, which dataset {table.root} lacks "
                         f"(cameras: {available}). Pass --dataset.camera_key=<camera> to evaluate on another view.")
    if cams[0] != table.camera_key:
        logger.info("evaluating on %s, the camera the encoders were pretrained on", cams[0])
    return replace(table, camera_key=cams[0])


def resolve_stride(encoders, explicit: int | None) -> int:
    """The pair stride: explicit, else the checkpoints' frameskip (their model step), else 1."""
    if explicit is not None:
        return explicit
    skips = sorted({e.facts.frameskip for e in encoders if getattr(e, "facts", None)})
    if len(skips) > 1:
        raise ValueError(f"the compared encoders have different frameskips {skips}; set --pair_stride explicitly")
    return skips[0] if skips else 1
