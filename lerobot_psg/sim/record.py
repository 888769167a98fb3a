"""Record scripted / oracle demonstrations as a LeRobotDataset v3.

    lerobot-psg-record --env=aloha_transfer_cube --num_episodes=50 --root=data/aloha_tc --image_size=96 --cameras=top
    lerobot-psg-record --env=libero_goal --task=all --num_episodes=50 --root=data/libero_goal   # the libero extra

Only successful episodes are written (an episode is generated completely in memory first, so a failed or crashed
episode never reaches the dataset). The success rate is printed and stored in ``meta/psg_recording.json``. The
dataset is written whole or not at all (lerobot_psg.staging): an error or Ctrl-C leaves ``--root`` as it was.
The episodes generated so far are kept beside it (lerobot_psg.sim.episode_cache), so the same command with
``--resume`` continues an interrupted recording instead of starting over.
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from lerobot_psg.recording_meta import write_recording_meta
from lerobot_psg.sim.episode_cache import EpisodeCache
from lerobot_psg.sim.features import (ALOHA_HUB_EPISODE_LENGTH, ENV_NAMES, ENV_SPECS, dataset_features,
                                      hub_layout_features, render_size_for)
from lerobot_psg.sim.libero_offline import LiberoOfflineError
from lerobot_psg.staging import refuse_existing, staged_dir

MAX_DEMO_SEED = 999  # lerobot-eval seeds start at 1000
# The frames are stored as AV1 video (LeRobot's libsvtav1 encoder), which fails on small frames, or kills the
# process with SIGFPE (measured here: 24x24 and 32x24 (HxW) crash, 32x32 works).
MIN_IMAGE_SIDE = 32


def _parse_hw(size, what: str) -> tuple[int, int]:
    """96, "96", "96x128", (96, 128) -> (height, width)."""
    try:
        if isinstance(size, str):
            parts = size.lower().replace(",", "x").split("x")
            if len(parts) > 2:
                raise ValueError
            return (int(parts[0]), int(parts[0])) if len(parts) == 1 else (int(parts[0]), int(parts[1]))
        if isinstance(size, int):
            return size, size
        h, w = size
        return int(h), int(w)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be N or HxW (e.g. 96 or 96x128), got {size!r}") from None


def _image_hw(image_size) -> tuple[int, int]:
    hw = _parse_hw(image_size, "image_size")
    if min(hw) < MIN_IMAGE_SIDE:
        raise ValueError(f"image_size {hw[0]}x{hw[1]} is too small: the frames are stored as AV1 video, whose encoder "
                         f"fails (or crashes the process) below {MIN_IMAGE_SIDE} pixels a side. Record at "
                         f"{MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE} or more; the encoders resize frames themselves.")
    return hw


def _render_hw(render_size, image_hw: tuple[int, int], env: str) -> tuple[int, int] | None:
    """The size the cameras are rendered at before being area-averaged to image_hw, or None (rendered at it)."""
    if render_size is None:
        return None
    hw = _parse_hw(render_size, "render_size")
    if ENV_SPECS[env].family != "aloha":
        raise ValueError(f"render_size is for the ALOHA envs (their stock env renders 480x640); {env} renders at "
                         "image_size: drop --render_size")
    return render_size_for(hw, image_hw)


def generate_episode(
    env: str,
    seed: int,
    cameras: Sequence[str],
    image_hw: tuple[int, int],
    cheap_shading: bool = True,
    episode_length: int | None = None,
    randomize: bool = False,
    render_hw: tuple[int, int] | None = None,
    tasks: tuple[str, ...] = (),
) -> dict[str, Any]:
    """One episode in memory: ``{"frames": {key: (T, ...)}, "success": bool, ...}``. ``render_hw`` (ALOHA only):
    the cameras are rendered at that size and area-averaged down to ``image_hw``. ``tasks`` (LIBERO-Goal): the task
    names the seeds go round."""
    spec = ENV_SPECS[env]
    length = episode_length or spec.episode_length
    if spec.family == "aloha":
        from lerobot_psg.sim import scripted

        task = env.removeprefix("aloha_")
        return scripted.record_episode(task, seed, tuple(cameras), image_hw, cheap_shading, length, randomize,
                                       render_hw)
    if render_hw is not None:
        raise ValueError(f"render_hw is for the ALOHA envs only, not {env}")
    if spec.family == "ogbench":
        from lerobot_psg.sim import ogbench_cube

        mode = "task" if env == "ogbench_cube_task" else "play"
        return ogbench_cube.record_episode(mode, seed, tuple(cameras), image_hw, cheap_shading, length)
    if spec.family == "fetch":
        from lerobot_psg.sim import fetch

        return fetch.record_episode(seed, tuple(cameras), image_hw, cheap_shading, length)
    if spec.family == "libero":
        from lerobot_psg.sim import libero_goal

        return libero_goal.record_episode(tuple(tasks), seed, tuple(cameras), image_hw, length)
    raise ValueError(env)


def _worker(job: tuple) -> tuple[int, dict]:
    seed = job[1]
    try:
        return seed, generate_episode(*job)
    except Exception as e:  # a crashed episode is reported, never written
        logging.exception("episode with seed %d crashed", seed)
        return seed, {"success": False, "error": repr(e)}


def _worker_init():
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MUJOCO_GL", "egl")


def default_episode_length(env: str, hub_layout: bool = False) -> int:
    """Frames per recorded episode when --episode_length is unset: the env's own, or the Hub's 400 for a recording
    laid out as the Hub's ALOHA datasets (the expert is done by frame 300 and holds the cube after it, as there)."""
    return ALOHA_HUB_EPISODE_LENGTH if hub_layout else ENV_SPECS[env].episode_length


def record_dataset(
    env: str,
    num_episodes: int,
    root: Path,
    image_size: int | tuple | str | None = None,
    cameras: Sequence[str] | str | None = None,
    seed_start: int = 0,
    num_workers: int = 1,
    overwrite: bool = False,
    cheap_shading: bool = True,
    episode_length: int | None = None,
    repo_id: str | None = None,
    randomize: bool = False,
    max_attempts: int | None = None,
    progress: bool = True,
    require_success: bool = True,
    env_state: bool = False,
    video: bool = True,
    render_size: int | tuple | str | None = None,
    resume: bool = False,
    hub_layout: bool = False,
    task: str | None = None,
) -> Path:
    """Record ``num_episodes`` successful episodes of ``env`` into a LeRobotDataset at ``root``; returns ``root``.

    ``require_success=False`` also keeps unsuccessful (but complete) episodes: for tiny truncated test fixtures,
    e.g. ``record_dataset("aloha_transfer_cube", 2, root, image_size=64, episode_length=100,
    require_success=False)``. Crashed episodes are never written. ``video=False`` stores the frames as lossless
    images instead of AV1 video: the frames a policy then trains on are the env's own (docs/history.md section 10
    measured a visual estimate twice as far off on live frames as on the decoded video of the same states).
    ``render_size`` (ALOHA): render the cameras at that size and area-average them down to ``image_size``; at the
    stock env's 480x640 with ``cheap_shading=False`` the frames are the stock env's as a psg_jepa policy sees them.
    ``resume``: continue an interrupted recording of the same settings from the episodes it kept beside ``root``
    (an unfinished recording there is refused without it, so that its episodes are not lost).
    ``hub_layout`` (ALOHA): write the dataset as the Hub's lerobot/aloha_sim_* are (hub_layout_features: the cameras,
    state, action and next.done, the Hub's names) and no meta/psg_recording.json: a dataset that tells nothing but
    what LeRobot's metadata tells, as one recorded elsewhere (the recording's log is printed only).
    ``task`` (libero_goal, required there): a LIBERO-Goal task name or id, a comma-separated list, or "all"; the
    episodes go round-robin over them (libero_goal.seed_task). ``image_size`` None: the env's default.
    """
    if env not in ENV_SPECS:
        raise ValueError(f"unknown env {env!r}; valid envs: {', '.join(ENV_NAMES)}")
    spec = ENV_SPECS[env]
    if cameras is None:  # the env's default: "top" for ALOHA, "front" for OGBench and Fetch, both LIBERO cameras
        cameras = spec.cameras if spec.family == "libero" else spec.cameras[:1]
    if isinstance(cameras, str):
        cameras = [c for c in cameras.split(",") if c]
    cameras = tuple(cameras)
    bad = [c for c in cameras if c not in spec.cameras]
    if bad or not cameras:
        raise ValueError(f"unknown camera(s) {bad or cameras} for {env}; valid cameras: {', '.join(spec.cameras)}")
    if num_episodes < 1:
        raise ValueError("num_episodes must be >= 1")
    # Every setting is checked before anything on disk is touched (an existing --root included).
    image_hw = _image_hw(spec.image_size if image_size is None else image_size)
    render_hw = _render_hw(render_size, image_hw, env)
    default_length = default_episode_length(env, hub_layout)
    if episode_length is not None and episode_length < 1:
        raise ValueError(f"episode_length must be >= 1 (or left unset for {env}'s {default_length}"
                         f"{' with --hub_layout' if hub_layout else ''}), got "
                         f"{episode_length}")
    length = episode_length or default_length
    max_attempts = max_attempts or 2 * num_episodes + 5
    if seed_start < 0 or seed_start > MAX_DEMO_SEED:
        raise ValueError(f"demo seeds must lie in 0..{MAX_DEMO_SEED} (lerobot-eval uses 1000+)")
    if hub_layout and spec.family != "aloha":
        raise ValueError(f"--hub_layout is the layout of the Hub's ALOHA datasets; {env} is not an ALOHA env")
    if hub_layout and env_state:
        raise ValueError("the Hub's ALOHA datasets have no observation.environment_state: drop --env_state or "
                         "--hub_layout")
    if env_state and not spec.env_state_names:
        raise ValueError(f"{env} has no object pose to record as observation.environment_state (only the ALOHA "
                         "tasks do); drop --env_state")
    tasks, cheap_shading, max_seed = _libero_settings(env, task, num_episodes, seed_start, randomize, cheap_shading)
    last_seed = min(seed_start + max_attempts - 1, max_seed)
    repo_id = repo_id or f"local/{env}"
    root = Path(root)
    refuse_existing(root, overwrite)
    # What an episode of a seed depends on: a resumed recording must have generated its kept episodes the same way.
    settings = {"env": env, "cameras": cameras, "image_hw": image_hw, "cheap_shading": cheap_shading,
                "episode_length": length, "randomize": randomize, "render_hw": render_hw}
    if tasks:
        settings["tasks"] = tasks
    cache = EpisodeCache.open(root, settings, resume)
    with staged_dir(root, overwrite) as staging:
        _record_into(staging, root, env, spec, num_episodes, image_hw, cameras, seed_start, last_seed, num_workers,
                     cheap_shading, length, repo_id, randomize, progress, require_success, env_state, video,
                     render_hw, cache, hub_layout, tasks)
    cache.discard()  # the dataset is complete
    return root


def _libero_settings(env: str, task: str | None, num_episodes: int, seed_start: int, randomize: bool,
                     cheap_shading: bool) -> tuple[tuple[str, ...], bool | None, int]:
    """The LIBERO-Goal task names of ``--task`` (() for the other envs, which take no --task), the shading setting
    to record (None for LIBERO: its frames are LeRobot's LiberoEnv's renders, as lerobot-eval's) and the last demo
    seed. Raises LiberoOfflineError (naming the fix) without the libero extra."""
    if ENV_SPECS[env].family != "libero":
        if task is not None:
            raise ValueError(f"--task picks the LIBERO-Goal task(s) of libero_goal; {env} takes no --task")
        return (), cheap_shading, MAX_DEMO_SEED
    if randomize:
        raise ValueError("--randomize varies the ALOHA expert's waypoints; libero_goal's experts have none: drop it")
    if not cheap_shading:
        raise ValueError("--cheap_shading is for the fast envs; libero_goal renders LeRobot's LiberoEnv as "
                         "lerobot-eval does (robosuite's shading): drop --cheap_shading")
    from lerobot_psg.sim import libero_goal

    tasks = libero_goal.resolve_tasks(task)
    left = libero_goal.last_seed(tasks) - seed_start + 1  # one init state per seed
    if num_episodes > left:
        raise ValueError(f"{num_episodes} episodes over {len(tasks)} task(s) from --seed_start={seed_start} would go "
                         f"past the {libero_goal.INIT_STATES_PER_TASK} init states of each task (room for "
                         f"{max(left, 0)}); ask for fewer episodes, more tasks or a lower --seed_start")
    return tasks, None, min(MAX_DEMO_SEED, libero_goal.last_seed(tasks))


def _episodes(jobs: list[tuple], cache: EpisodeCache, num_workers: int):
    """(seed, episode) in seed order: kept ones from the cache, the others generated (and kept as they arrive)."""
    todo = [job for job in jobs if job[1] not in cache]
    pool = None
    try:
        if num_workers > 1 and todo:
            pool = mp.get_context("spawn").Pool(num_workers, initializer=_worker_init)
            generated = pool.imap(_worker, todo)
        else:
            generated = map(_worker, todo)
        for job in jobs:
            seed = job[1]
            if seed in cache:
                yield seed, cache.load(seed)
                continue
            got, ep = next(generated)
            assert got == seed, (got, seed)
            cache.save(seed, ep)
            yield seed, ep
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()


def _record_into(staging: Path, root: Path, env: str, spec, num_episodes: int, image_hw: tuple[int, int],
                 cameras: tuple[str, ...], seed_start: int, last_seed: int, num_workers: int, cheap_shading: bool,
                 length: int, repo_id: str, randomize: bool, progress: bool, require_success: bool,
                 env_state: bool, video: bool, render_hw: tuple[int, int] | None, cache: EpisodeCache,
                 hub_layout: bool = False, tasks: tuple[str, ...] = ()) -> None:
    """Record into `staging`, which becomes `root` once this returns (the metadata written last)."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    features = (hub_layout_features(env, image_hw, cameras, video) if hub_layout
                else dataset_features(env, image_hw, cameras, env_state, video))
    t0 = time.time()
    ds = LeRobotDataset.create(
        repo_id=repo_id,
        fps=spec.fps,
        features=features,
        root=staging,
        robot_type=spec.robot_type,
        use_videos=video,
    )
    jobs = [(env, s, cameras, image_hw, cheap_shading, length, randomize, render_hw, tasks)
            for s in range(seed_start, last_seed + 1)]
    n_ok, n_succ, n_tried, seeds_ok, seeds_failed, errors = 0, 0, 0, [], [], {}
    kept = sum(job[1] in cache for job in jobs)
    if kept:
        print(f"[lerobot-psg-record] resuming: {kept} episode(s) kept by the interrupted run in {cache.folder}")
    bar = tqdm(total=num_episodes, desc=f"record {env}", unit="ep", disable=not progress)
    results = _episodes(jobs, cache, num_workers)
    try:
        for seed, ep in results:
            n_tried += 1
            n_succ += int(bool(ep.get("success")))
            if not ep.get("success"):
                seeds_failed.append(seed)
                if "error" in ep:
                    errors[seed] = ep["error"]
            if "frames" in ep and (ep.get("success") or not require_success):
                frames = {k: v for k, v in ep["frames"].items() if k in features}  # e.g. without the env state
                n = len(frames["action"])
                if "next.done" in features:  # the Hub layout's flag of an episode's last frame
                    frames["next.done"] = np.arange(n)[:, None] == n - 1
                try:
                    for t in range(n):
                        ds.add_frame({**{k: v[t] for k, v in frames.items()}, "task": ep.get("task", spec.task)})
                    ds.save_episode()
                except BaseException:
                    ds.clear_episode_buffer()
                    raise
                n_ok += 1
                seeds_ok.append(seed)
                bar.update(1)
            bar.set_postfix(success=f"{n_succ}/{n_tried}")
            if n_ok >= num_episodes:
                break
    finally:
        bar.close()
        results.close()  # stops the workers
        ds.finalize()
    if n_ok == 0:
        cache.discard()  # only failed attempts: nothing worth resuming
        first = next(iter(errors.values()), None)
        raise ValueError(
            f"no episode of {env} was {'successful' if require_success else 'complete'} in {n_tried} attempt(s) "
            f"(seeds {seed_start}..{seed_start + n_tried - 1}{f'; first error: {first}' if first else ''}), so "
            f"nothing was written to {root}. Check --episode_length (the expert needs time to finish), try other "
            "seeds (--seed_start), or keep unsuccessful episodes with --keep_failed.")
    elapsed = time.time() - t0
    rate = n_succ / max(n_tried, 1)
    meta = {
        "env": env,
        "num_episodes": n_ok,
        "attempts": n_tried,
        "success_rate": rate,
        "seeds": seeds_ok,
        "failed_seeds": seeds_failed,
        "errors": {str(k): v for k, v in errors.items()},
        "image_hw": list(image_hw),
        "cameras": list(cameras),
        # What consumers would otherwise be told by hand (psg_world_model reads these as its defaults).
        "default_camera": f"observation.images.{cameras[0]}",
        "joint_indices": list(spec.joint_indices),
        "env_state": env_state,
        "video": video,
        "cheap_shading": cheap_shading,
        "render_hw": list(render_hw) if render_hw else None,  # rendered at this size, area-averaged to image_hw
        "episode_length": length,
        "randomize": randomize,
        "require_success": require_success,
        "seconds": round(elapsed, 2),  # of the last run only, when it was resumed
        "resumed_episodes": kept,
    }
    if tasks:  # which LIBERO-Goal tasks and init states the demos are, and the expert's success on each task
        from lerobot_psg.sim import libero_goal

        meta["libero"] = libero_goal.recording_meta(tasks, seeds_ok, seeds_failed)
    if hub_layout:  # nothing beyond LeRobot's own metadata: the recording's log goes to the terminal only
        print("[lerobot-psg-record] --hub_layout: no meta/psg_recording.json written (seeds "
              f"{seeds_ok[0]}..{seeds_ok[-1]}, {len(seeds_failed)} failed)")
    else:
        write_recording_meta(staging, meta)
    print(f"[lerobot-psg-record] {env}: {n_ok} episodes written, success rate {rate:.1%} ({n_succ}/{n_tried}), "
          f"{elapsed:.1f} s -> {root}")
    if n_ok < num_episodes:
        print(f"[lerobot-psg-record] WARNING: only {n_ok}/{num_episodes} episodes within the seed budget")


def _bool(s: str) -> bool:
    if s.lower() in ("1", "true", "yes", "y", "on"):
        return True
    if s.lower() in ("0", "false", "no", "n", "off"):
        return False
    raise argparse.ArgumentTypeError(f"not a boolean: {s}")


def argument_parser() -> argparse.ArgumentParser:
    """lerobot-psg-record's flags (a driver that builds its command can check it against them)."""
    p = argparse.ArgumentParser(prog="lerobot-psg-record", description=__doc__.split("\n\n")[0])
    p.add_argument("--env", required=True, help=f"one of: {', '.join(ENV_NAMES)}")
    p.add_argument("--num_episodes", type=int, default=50)
    p.add_argument("--root", required=True, type=Path)
    p.add_argument("--task", default=None,
                   help="libero_goal: the LIBERO-Goal task(s), a name or id 0-9, a comma-separated list, or all "
                        "(the episodes go round-robin over them)")
    p.add_argument("--image_size", default=None, help="96 or HxW, e.g. 96x128 (default: 96; 128 for libero_goal)")
    p.add_argument("--cameras", default=None,
                   help="comma-separated camera names (default: the env's first; both for libero_goal)")
    p.add_argument("--seed_start", type=int, default=0)
    p.add_argument("--num_workers", type=int, default=1)
    p.add_argument("--overwrite", nargs="?", const=True, default=False, type=_bool)
    p.add_argument("--cheap_shading", nargs="?", const=True, default=True, type=_bool)
    p.add_argument("--render_size", default=None,
                   help="ALOHA: render the cameras at this HxW and area-average them down to --image_size (480x640 "
                        "with --cheap_shading=false: the stock env's frames as the policy sees them; slow)")
    p.add_argument("--episode_length", type=int, default=None,
                   help="frames per episode (default: the env's; 400 with --hub_layout, as the Hub's ALOHA datasets)")
    p.add_argument("--repo_id", default=None)
    p.add_argument("--keep_failed", nargs="?", const=True, default=False, type=_bool,
                   help="also write complete but unsuccessful episodes (for truncated test fixtures)")
    p.add_argument("--randomize", nargs="?", const=True, default=False, type=_bool,
                   help="randomize the expert's waypoints per seed (ALOHA)")
    p.add_argument("--env_state", nargs="?", const=True, default=False, type=_bool,
                   help="also record the object pose(s) as observation.environment_state (ALOHA). Off by default: "
                        "stock policies such as ACT read that key whenever it exists, and then need it at eval")
    p.add_argument("--video", nargs="?", const=True, default=True, type=_bool,
                   help="store the frames as AV1 video (default; small) or, with --video=false, as lossless images "
                        "(larger; the frames then equal the env's renders, which lossy video does not)")
    p.add_argument("--hub_layout", nargs="?", const=True, default=False, type=_bool,
                   help="ALOHA: lay the dataset out as the Hub's lerobot/aloha_sim_* are (the cameras, state, action "
                        "and next.done with the Hub's names; no meta/psg_recording.json), as a dataset recorded "
                        "elsewhere")
    p.add_argument("--resume", nargs="?", const=True, default=False, type=_bool,
                   help="continue an interrupted recording of the same command from the episodes it kept in "
                        "<root>.episodes/ (without it, an unfinished recording there is refused)")
    return p


def main(argv: Sequence[str] | None = None) -> None:
    p = argument_parser()
    a = p.parse_args(argv)
    if a.env not in ENV_SPECS:
        p.error(f"unknown env {a.env!r}; valid envs: {', '.join(ENV_NAMES)}")
    try:
        record_dataset(
            env=a.env,
            num_episodes=a.num_episodes,
            root=a.root,
            image_size=a.image_size,
            cameras=a.cameras,
            seed_start=a.seed_start,
            num_workers=a.num_workers,
            overwrite=a.overwrite,
            cheap_shading=a.cheap_shading,
            episode_length=a.episode_length,
            repo_id=a.repo_id,
            randomize=a.randomize,
            require_success=not a.keep_failed,
            env_state=a.env_state,
            video=a.video,
            render_size=a.render_size,
            resume=a.resume,
            hub_layout=a.hub_layout,
            task=a.task,
        )
    except (ValueError, FileExistsError, LiberoOfflineError) as e:
        print(f"lerobot-psg-record: error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
