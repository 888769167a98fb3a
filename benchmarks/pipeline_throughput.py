"""End-to-end pretraining throughput on recorded data against the model alone, side by side in one run.

1. model-only  benchmarks/pretrain_throughput.py's `measure` (its own child process: synthetic tensors, no data),
               same model size, batch and variant as the end-to-end runs; once before and once after them, so a
               neighbour that comes or goes during the run shows as a spread, not as a pipeline effect.
2. end-to-end  the real `lerobot-train --policy.type=psg_world_model` on --root with the main job's pretraining
               settings (the "pretrain" list of --config; only --steps, --num_workers, --log_freq and the checkpoint
               saving are replaced), for each --video_backends x --workers. Step time is LeRobot's own
               updt_s + data_s (its log lines, each the mean over log_freq steps) over the windows after --warmup
               steps; frames/s = batch x num_frames / step time, and each is given as % of model-only.
3. breakdown   where a sample's time goes, in this process, timed piece by piece the way LeRobot's
               DatasetReader.get_item does it (row fetch, query indices, one HF query per windowed non-video key,
               timestamp query, video decode), the whole sample, and default_collate of a batch: once with the
               keys the plugin windows (lerobot_psg/dataset_windows.py) and once with every observation.* key
               windowed, as LeRobot does for other policies: the plugin's fix as a before/after.
4. backends    each of --video_backends (LeRobot's --dataset.video_backend); one that cannot load here (torchcodec
               without a system FFmpeg) is reported as unavailable with the reason, not run.

    python benchmarks/pipeline_throughput.py                              # outputs/main_job/data, pyav+torchcodec
    python benchmarks/pipeline_throughput.py --workers 1 --steps 30 --warmup 10 --json out.json
    python benchmarks/pipeline_throughput.py --root <dataset> --policy.model_size=tiny --batch_size=4  # any other
                                             # --flag=value is a lerobot-train flag replacing the config's
    python benchmarks/pipeline_throughput.py --from_json out.json --report   # the marked section of docs/scaling.md

Timings need an idle machine: the load average is recorded at start and end, and a report taken with a load
average above 1.5 at start says in bold that its figures are not timings.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import re
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pretrain_throughput import measure
from results_section import REPO, git_commit, write_section

from lerobot_psg.recipe import flag_value

BIN = Path(sys.executable).parent
SCALING_MD = REPO / "docs" / "scaling.md"
SECTION = "pipeline_throughput"
DEFAULT_CONFIG = REPO / "configs" / "policy" / "aloha_transfer_cube_cpu.json"
DEFAULT_ROOT = REPO / "outputs" / "main_job" / "data"
# The flags this benchmark sets itself; everything else of the config's pretraining list is passed unchanged.
OWN_FLAGS = ("--steps", "--num_workers", "--log_freq", "--save_freq", "--save_checkpoint", "--output_dir")
BUSY_LOAD = 1.5  # load average (1 min) above which a 2-core machine is shared and the figures are not timings
GOAL_PCT = 90.0  # issue 11: end-to-end at least 90% of model-only with the best worker setting


# --- the pretraining command --------------------------------------------------------------------------------------
def flag_key(arg: str) -> str:
    return arg.split("=", 1)[0]


def merge_flags(base: list[str], overrides: list[str]) -> list[str]:
    """`base` with each flag of `overrides` replacing the same flag (or appended when new), order kept."""
    merged = {flag_key(a): a for a in base}
    merged.update({flag_key(a): a for a in overrides})
    return list(merged.values())


def pretrain_flags(config: dict, overrides: list[str]) -> list[str]:
    """The config's pretraining flags less the ones this benchmark sets, with --overrides applied."""
    return [a for a in merge_flags(config["pretrain"], overrides) if flag_key(a) not in OWN_FLAGS]


def policy_config(flags: list[str]):
    """The PSGWorldModelConfig lerobot-train builds from these flags (its --policy.* part, parsed by draccus)."""
    import draccus

    from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig

    args = ["--" + a.removeprefix("--policy.") for a in flags if a.startswith("--policy.")]
    return draccus.parse(PSGWorldModelConfig, args=args)


def train_cmd(flags: list[str], a, backend: str, workers: int, output_dir: Path) -> list[str]:
    return [str(BIN / "lerobot-train"), "--policy.type=psg_world_model", f"--dataset.repo_id={a.repo_id}",
            f"--dataset.root={a.root}", f"--dataset.video_backend={backend}", *flags, f"--policy.device={a.device}",
            "--wandb.enable=false", f"--steps={a.steps}", f"--num_workers={workers}", f"--log_freq={a.log_freq}",
            "--save_checkpoint=false", f"--output_dir={output_dir}"]


# --- end to end: lerobot-train and its log ------------------------------------------------------------------------
LOG_LINE = re.compile(r"step:(\S+) .*?updt_s:(\d+(?:\.\d+)?) data_s:(\d+(?:\.\d+)?)")


def parse_step_windows(text: str, log_freq: int) -> list[dict]:
    """LeRobot's log windows, oldest first: {step, updt_s, data_s}, each the mean over the log_freq steps that end
    at `step`. The step is counted from the line's position (LeRobot prints it as 1K past 999)."""
    windows = []
    for line in re.split(r"[\r\n]", text):
        m = LOG_LINE.search(line)
        if m:
            windows.append(dict(step=(len(windows) + 1) * log_freq, updt_s=float(m[2]), data_s=float(m[3])))
    return windows


def step_time(windows: list[dict], warmup: int, log_freq: int) -> dict | None:
    """Mean updt_s, data_s and their sum over the windows that start after `warmup` steps."""
    kept = [w for w in windows if w["step"] - log_freq >= warmup]
    if not kept:
        return None
    updt = statistics.fmean(w["updt_s"] for w in kept)
    data = statistics.fmean(w["data_s"] for w in kept)
    return dict(windows=len(kept), steps_timed=len(kept) * log_freq, updt_s=updt, data_s=data, step_s=updt + data)


def run_end_to_end(flags: list[str], a, backend: str, workers: int, frames_per_step: int, log_dir: Path) -> dict:
    log = log_dir / f"train_{backend}_w{workers}.log"
    env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"), HF_HUB_OFFLINE="1",
               WANDB_MODE="disabled")
    with tempfile.TemporaryDirectory(prefix="psg_pipeline_") as tmp:
        cmd = train_cmd(flags, a, backend, workers, Path(tmp) / "run")
        start = time.time()
        with open(log, "w") as fh:
            try:
                rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, timeout=a.timeout).returncode
            except subprocess.TimeoutExpired:
                rc = "timeout"
        wall = time.time() - start
    text = log.read_text(errors="replace")
    result = dict(backend=backend, workers=workers, rc=rc, wall_s=round(wall, 1), log=str(log),
                  cmd=shlex.join(cmd))
    timed = step_time(parse_step_windows(text, a.log_freq), a.warmup, a.log_freq)
    if rc != 0 or timed is None:
        tail = [line for line in re.split(r"[\r\n]", text) if line.strip()][-5:]
        return result | dict(ok=False, error=" | ".join(tail)[-800:] or f"no log lines after step {a.warmup}")
    return result | dict(ok=True, **timed, frames_per_s=frames_per_step / timed["step_s"])


# --- model only -------------------------------------------------------------------------------------------------
def run_model_only(size: str, batch: int, variant: str, a) -> dict:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    args = dict(size=size, batch=batch, variant=variant, device=a.device, dtype="fp32", steps=a.model_steps,
                warmup=a.model_warmup, threads=int(os.environ.get("OMP_NUM_THREADS", "1")))
    proc = ctx.Process(target=measure, args=(args, q))
    proc.start()
    result = q.get()
    proc.join()
    return result


# --- video backends ---------------------------------------------------------------------------------------------
def backend_unavailable(backend: str) -> str | None:
    """Why `backend` cannot decode here, in one line, or None when it loads."""
    import importlib

    module = {"pyav": "av", "torchcodec": "torchcodec"}.get(backend)
    if module is None:
        return f"unknown video backend {backend!r} (LeRobot knows pyav and torchcodec)"
    try:
        importlib.import_module(module)
    except Exception as e:  # torchcodec raises RuntimeError wrapping the OSErrors of each FFmpeg version it tried
        first = (str(e).strip().splitlines() or [""])[0].split(". Likely causes")[0].strip()
        missing = sorted(set(re.findall(r"(lib\w+\.so\.\d+): cannot open shared object file", str(e))))
        why = f"{type(e).__name__}: {first}"
        if missing:
            why += f" ({', '.join(missing)} not found: no system FFmpeg; Debian/Ubuntu: apt-get install ffmpeg)"
        return why
    return None


# --- where a sample's time goes ---------------------------------------------------------------------------------
def timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t


def sample_breakdown(a, delta_timestamps: dict | None, backend: str, batch: int, indices: list[int]) -> dict:
    """Per-sample cost of each piece of DatasetReader.get_item (mean ms over `indices`), the whole sample, and
    default_collate of batches of `batch` of those samples."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from torch.utils.data import default_collate

    # As lerobot.datasets.factory.make_dataset builds it for lerobot-train.
    ds = LeRobotDataset(a.repo_id, root=a.root, delta_timestamps=delta_timestamps, video_backend=backend,
                        return_uint8=True, tolerance_s=1e-4)
    ds.hf_dataset  # LeRobot's public property: creates the dataset's reader and loads its rows
    reader = ds.reader
    video_keys = set(ds.meta.video_keys)
    for idx in indices[:2]:
        ds[idx]  # opens the video files and warms the caches; not counted
    parts: dict[str, list[float]] = {k: [] for k in ("row", "query_indices", "timestamps", "video", "sample")}
    per_key: dict[str, list[float]] = {}
    items = []
    for idx in indices:
        row, dt = timed(reader.hf_dataset.__getitem__, idx)
        parts["row"].append(dt)
        ep_idx, abs_idx = row["episode_index"].item(), row["index"].item()
        query_indices = None
        if reader.delta_indices is not None:
            (query_indices, _), dt = timed(reader._get_query_indices, abs_idx, ep_idx)
            parts["query_indices"].append(dt)
            for key, q_idx in query_indices.items():
                if key not in video_keys:
                    _, dt = timed(reader._query_hf_dataset, {key: q_idx})
                    per_key.setdefault(key, []).append(dt)
        if video_keys:
            query_ts, dt = timed(reader._get_query_timestamps, row["timestamp"].item(), query_indices)
            parts["timestamps"].append(dt)
            _, dt = timed(reader._query_videos, query_ts, ep_idx)
            parts["video"].append(dt)
        item, dt = timed(ds.__getitem__, idx)
        parts["sample"].append(dt)
        items.append(item)
    collate = []
    for start in range(0, max(len(items) - batch + 1, 1), batch):
        chunk = (items * (batch // len(items) + 1))[start:start + batch]
        _, dt = timed(default_collate, chunk)
        collate.append(dt)

    def ms(values):
        return 1000 * statistics.fmean(values) if values else 0.0

    hf_query = {k: ms(v) for k, v in per_key.items()}
    out = dict(windowed_keys=sorted(delta_timestamps or {}), samples=len(indices), backend=backend,
               **{f"{k}_ms": ms(v) for k, v in parts.items()}, hf_query_ms=hf_query,
               hf_query_total_ms=sum(hf_query.values()), collate_ms=ms(collate), collate_batches=len(collate))
    out["batch_ms"] = batch * out["sample_ms"] + out["collate_ms"]  # one worker's time to build one batch
    return out


def preload_ms(a, cfg, batch: int, indices: list[int]) -> float:
    """Per-sample cost of the policy's own state and action windows (preload_state_actions: built in the training
    process from memory, lerobot_psg/pretrain/preloaded_windows.py), in batches of `batch` of `indices`."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_psg.pretrain.preloaded_windows import PreloadedWindows
    from lerobot_psg.pretrain.processor_psg_world_model import make_psg_world_model_pre_post_processors

    meta = LeRobotDatasetMetadata(a.repo_id, root=a.root)
    normalize, _ = make_psg_world_model_pre_post_processors(cfg, meta.stats)
    windows = PreloadedWindows(cfg.state_keys, a.root, normalize, cfg.num_frames, cfg.frameskip)
    index = torch.as_tensor(indices)
    windows.windows(index[:batch], "cpu")  # warm
    times = [timed(windows.windows, index[i:i + batch], "cpu")[1] / len(index[i:i + batch])
             for i in range(0, len(index), batch)]
    return 1000 * statistics.fmean(times)


def breakdowns(a, cfg, backend: str, batch: int) -> dict:
    """The sample breakdown three ways: the plugin's windows now (LeRobot windows the camera, the policy builds
    the state and action windows from memory: preload_state_actions), the plugin's keys all windowed by LeRobot
    (preload_state_actions=false), and every observation.* key windowed (LeRobot's rule for other policies)."""
    import dataclasses
    import random

    from lerobot.datasets import factory
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(a.repo_id, root=a.root)
    # Looked up now, after the config exists: its __post_init__ installs the plugin's wrapper.
    resolve = factory.resolve_delta_timestamps
    every_observation = getattr(resolve, "__wrapped__", resolve)  # LeRobot's own rule, under the plugin's wrapper
    rng = random.Random(0)
    indices = [rng.randrange(meta.total_frames) for _ in range(a.samples)]
    lerobot_windows = dataclasses.replace(cfg, preload_state_actions=False)
    modes = dict(plugin=sample_breakdown(a, resolve(lerobot_windows, meta), backend, batch, indices),
                 every_observation=sample_breakdown(a, every_observation(cfg, meta), backend, batch, indices))
    if cfg.preload_state_actions:
        preloaded = sample_breakdown(a, resolve(cfg, meta), backend, batch, indices)
        preloaded["preload_ms"] = preload_ms(a, cfg, batch, indices)
        preloaded["batch_ms"] += batch * preloaded["preload_ms"]
        modes = dict(preloaded=preloaded, **modes)
    return modes


# --- machine ----------------------------------------------------------------------------------------------------
def machine() -> dict:
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), "unknown")
    mem_kb = next((int(line.split()[1]) for line in Path("/proc/meminfo").read_text().splitlines()
                   if line.startswith("MemTotal:")), 0)
    info = dict(cpu=cpu, cores=os.cpu_count(), cores_usable=len(os.sched_getaffinity(0)),
                ram_gib=round(mem_kb / 2**20, 1), python=sys.version.split()[0],
                omp_num_threads=os.environ.get("OMP_NUM_THREADS"))
    from importlib import metadata

    for pkg in ("torch", "lerobot", "datasets", "av", "torchcodec"):
        try:
            info[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return info


def load_average() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


# --- data -------------------------------------------------------------------------------------------------------
def ensure_dataset(a, config: dict) -> None:
    """--root as given; the default root when it is missing is recorded from --config's env (small: --episodes)."""
    if (Path(a.root) / "meta" / "info.json").is_file():
        return
    if a.root_given:
        raise SystemExit(f"--root {a.root} is not a LeRobotDataset (no meta/info.json)")
    a.root = str(REPO / "outputs" / "pipeline_throughput" / "data")
    if (Path(a.root) / "meta" / "info.json").is_file():
        return
    record = config.get("record", {})
    cmd = [str(BIN / "lerobot-psg-record"), f"--env={config['env']}", f"--num_episodes={a.episodes}",
           f"--root={a.root}", f"--repo_id={a.repo_id}", "--overwrite"]
    if "image_size" in record:
        cmd.append(f"--image_size={'x'.join(map(str, record['image_size']))}")
    if record.get("cameras"):
        cmd.append(f"--cameras={','.join(record['cameras'])}")
    if record.get("env_state"):
        cmd.append("--env_state")
    print(f"[data] {DEFAULT_ROOT} missing; recording {a.episodes} episodes: {shlex.join(cmd)}", flush=True)
    subprocess.run(cmd, check=True)


# --- output -----------------------------------------------------------------------------------------------------
def pct(value: float, reference: float) -> float:
    return 100.0 * value / reference


def table(result: dict) -> str:
    """The end-to-end runs against model-only; the last column says how much of the gap is in the update itself
    (LeRobot's update_policy: forward, backward, clipping, optimizer and scheduler) rather than in waiting for data."""
    m = result["model_only"]
    lines = ["| run | workers | updt_s | data_s | step s | frames/s | % of model-only | updt_s / model-only step |",
             "|---|---|---|---|---|---|---|---|",
             f"| model-only ({result['settings']['model_size']}, batch {result['settings']['batch']}) | - | - | - | "
             f"{m['step_s']:.3f} | {m['frames_per_s']:.1f} | 100 | 1 |"]
    for r in result["end_to_end"]:
        if r["ok"]:
            lines.append(f"| lerobot-train {r['backend']} | {r['workers']} | {r['updt_s']:.3f} | {r['data_s']:.3f} | "
                         f"{r['step_s']:.3f} | {r['frames_per_s']:.1f} | {r['pct_of_model_only']:.1f} | "
                         f"{r['updt_s'] / m['step_s']:.2f} |")
        else:
            lines.append(f"| lerobot-train {r['backend']} | {r['workers']} | failed (rc {r['rc']}, {r['log']}) "
                         "| | | | | |")
    for backend in result["unavailable_backends"]:
        lines.append(f"| lerobot-train {backend} | - | unavailable (below) | | | | | |")
    lines += [f"\n{backend} unavailable: {why}" for backend, why in result["unavailable_backends"].items()]
    return "\n".join(lines)


BREAKDOWN_MODES = {  # column order; a JSON from before the preload has no `preloaded` mode
    "preloaded": "camera by LeRobot, state and action from memory (default)",
    "plugin": "the plugin's keys by LeRobot (preload_state_actions=false)",
    "every_observation": "every observation.* key by LeRobot",
}


def breakdown_table(result: dict) -> str:
    def cell(mode: dict, key: str) -> str:  # a key that is not windowed is not queried on its own: no cost to show
        return f"{mode['hf_query_ms'][key]:.2f}" if key in mode["hf_query_ms"] else "-"

    lines = []
    for backend, by_mode in result["breakdown"].items():
        modes = [(name, by_mode[name]) for name in BREAKDOWN_MODES if name in by_mode]
        keys = sorted(set().union(*(m["hf_query_ms"] for _, m in modes)))
        first = modes[0][1]
        lines += [f"Per sample, {backend}, mean of {first['samples']} samples (ms), by what builds the windows "
                  "(keys windowed by LeRobot: " + "; ".join(f"{BREAKDOWN_MODES[n].split(' (')[0]}: "
                                                           f"{len(m['windowed_keys'])}" for n, m in modes) + ")", "",
                  "| piece | " + " | ".join(BREAKDOWN_MODES[n] for n, _ in modes) + " |",
                  "|---|" + "---|" * len(modes)]

        def row(name: str, fmt) -> str:
            return f"| {name} | " + " | ".join(fmt(m) for _, m in modes) + " |"

        for name, k in (("row fetch", "row_ms"), ("query indices", "query_indices_ms"),
                        ("timestamp query", "timestamps_ms"), ("video decode", "video_ms")):
            lines.append(row(name, lambda m, k=k: f"{m[k]:.2f}"))
        lines += [row(f"HF query `{k}`", lambda m, k=k: cell(m, k)) for k in keys]
        lines += [row("HF queries, all", lambda m: f"{m['hf_query_total_ms']:.2f}"),
                  row("**whole sample** (`dataset[i]`, in a worker)", lambda m: f"**{m['sample_ms']:.2f}**"),
                  row("state and action windows from memory (in the training process)",
                      lambda m: f"{m['preload_ms']:.3f}" if "preload_ms" in m else "-"),
                  row(f"default_collate of {result['settings']['batch']}", lambda m: f"{m['collate_ms']:.2f}"),
                  row("one batch (batch x (sample + windows) + collate)", lambda m: f"{m['batch_ms']:.1f}"), ""]
    return "\n".join(lines)


def report_body(result: dict) -> str:
    mach, s = result["machine"], result["settings"]
    load0, load1 = result["load_average_start"], result["load_average_end"]
    body = []
    if load0[0] > BUSY_LOAD:
        body += [f"**Warning: load average {load0[0]} at start (above {BUSY_LOAD} on this {mach['cores']}-core "
                 "machine): another job shared it, so the figures below are not timings.**", ""]
    body += [f"Machine: {mach['cpu']}, {mach['cores']} cores ({mach['cores_usable']} usable), {mach['ram_gib']} GiB "
             f"RAM, Python {mach['python']}, torch {mach.get('torch')}, lerobot {mach.get('lerobot')}, datasets "
             f"{mach.get('datasets')}, OMP_NUM_THREADS={mach['omp_num_threads']}. Load average (1/5/15 min) "
             f"{'/'.join(map(str, load0))} at start, {'/'.join(map(str, load1))} at end. Date {result['date']}, "
             f"commit {result['commit']}.", "",
             "```bash", result["command"], "```", "",
             f"Data: `{s['root']}` ({s['episodes']} episodes, {s['frames']} frames, camera `{s['camera']}`, "
             f"{'video' if s['video'] else 'images'}). Pretraining flags (from `{s['config']}`, with "
             f"--steps={s['steps']}, --log_freq={s['log_freq']}, no checkpoint): `{' '.join(s['flags'])}`. "
             f"Step time is LeRobot's updt_s + data_s over steps {s['warmup'] + 1}-{s['steps']} ({s['warmup']} "
             f"warmup steps left out); frames/s = batch {s['batch']} x {s['num_frames']} frames / step time. "
             f"Model-only: `benchmarks/pretrain_throughput.py`'s `measure`, {s['model_steps']} steps after "
             f"{s['model_warmup']}, run before and after the end-to-end runs "
             f"({', '.join('%.1f' % r['frames_per_s'] for r in result['model_only']['runs'])} frames/s; their "
             "mean is the 100%). The last column is above 1 where an update inside lerobot-train costs more than "
             "the model's own step (LeRobot's update_policy and the policy's batch handling, or a DataLoader worker "
             "taking a core from it), as against data_s, the wait for the next batch.", "", table(result), ""]
    best = max((r for r in result["end_to_end"] if r["ok"]), key=lambda r: r["frames_per_s"], default=None)
    if best:
        verdict = "met" if best["pct_of_model_only"] >= GOAL_PCT else "not met"
        body += [f"Best end-to-end: {best['backend']}, {best['workers']} worker(s), {best['pct_of_model_only']:.1f}% "
                 f"of model-only (goal {GOAL_PCT:.0f}%: {verdict}).", ""]
    body += [breakdown_table(result)]
    return "\n".join(body).rstrip()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--root", help=f"a local LeRobotDataset (default {DEFAULT_ROOT.relative_to(REPO)}, recorded "
                                  "under outputs/pipeline_throughput/data when missing)")
    p.add_argument("--repo_id", help="default local/<the config's env>")
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="its \"pretrain\" list gives the training flags")
    p.add_argument("--workers", default="0,1,2", help="DataLoader workers to run, comma-separated")
    p.add_argument("--video_backends", default="pyav,torchcodec", help="LeRobot's --dataset.video_backend values")
    p.add_argument("--steps", type=int, default=80)
    p.add_argument("--warmup", type=int, default=20, help="first steps left out (a multiple of --log_freq)")
    p.add_argument("--log_freq", type=int, default=10)
    p.add_argument("--model_steps", type=int, default=20, help="timed steps of each model-only run")
    p.add_argument("--model_warmup", type=int, default=3)
    p.add_argument("--samples", type=int, default=64, help="samples timed in the breakdown (per mode and backend)")
    p.add_argument("--episodes", type=int, default=10, help="episodes to record when the default root is missing")
    p.add_argument("--device", default=None, help="default the config's device")
    p.add_argument("--timeout", type=float, default=3600, help="seconds per lerobot-train run")
    p.add_argument("--out", default=str(REPO / "outputs" / "pipeline_throughput"), help="logs and the JSON go here")
    p.add_argument("--json", help="write the results here (default <out>/pipeline_throughput.json)")
    p.add_argument("--from_json", help="do not run: read these results (for --report)")
    p.add_argument("--report", nargs="?", const=str(SCALING_MD), default=None,
                   help=f"write the marked section into this file (default {SCALING_MD.relative_to(REPO)})")
    a, a.overrides = p.parse_known_args(argv)
    bad = [x for x in a.overrides if not x.startswith("--") or "=" not in x or flag_key(x) in OWN_FLAGS]
    if bad:
        p.error(f"not a benchmark option nor a lerobot-train --flag=value replacing the config's: {bad} (this "
                f"benchmark sets {', '.join(OWN_FLAGS)} itself)")

    if a.from_json:
        result = json.loads(Path(a.from_json).read_text())
    else:
        result = run(a, p, sys.argv[1:] if argv is None else argv)
    print(table(result))
    print()
    print(breakdown_table(result))
    if result["load_average_start"][0] > BUSY_LOAD:
        print(f"WARNING: load average {result['load_average_start'][0]} at start (> {BUSY_LOAD}): these figures are "
              "not timings", file=sys.stderr)
    if a.report:
        path = write_section(SECTION, "End-to-end pretraining throughput", report_body(result), Path(a.report))
        print(f"[report] {path}")


def run(a, p, argv: list[str]) -> dict:
    if a.warmup % a.log_freq or a.steps <= a.warmup:
        p.error("--warmup must be a multiple of --log_freq and below --steps")
    command = shlex.join(["python", "benchmarks/pipeline_throughput.py", *argv])
    load_start = load_average()
    if load_start[0] > BUSY_LOAD:
        print(f"WARNING: load average {load_start[0]} (> {BUSY_LOAD}): the machine is shared, these figures will not "
              "be timings", file=sys.stderr, flush=True)
    config = json.loads(Path(a.config).read_text())
    a.device = a.device or config.get("device", "cpu")
    a.repo_id = a.repo_id or f"local/{config['env']}"
    a.root_given = a.root is not None
    a.root = a.root or str(DEFAULT_ROOT)
    ensure_dataset(a, config)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)

    flags = pretrain_flags(config, a.overrides)
    cfg = policy_config(flags)
    batch = int(flag_value(flags, "batch_size", "8"))  # 8: lerobot-train's default
    if cfg.num_frames != 4:
        p.error("model-only (pretrain_throughput.measure) trains on 4 frames; run with --policy.num_frames=4")
    frames_per_step = batch * cfg.num_frames

    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(a.repo_id, root=a.root)
    cameras = list(meta.camera_keys)
    camera = sorted(cfg.windowed_keys(meta) & set(cameras))
    settings = dict(root=a.root, repo_id=a.repo_id, config=os.path.relpath(a.config, REPO), flags=flags,
                    model_size=cfg.model_size, variant=cfg.variant, batch=batch, num_frames=cfg.num_frames,
                    steps=a.steps, warmup=a.warmup, log_freq=a.log_freq, model_steps=a.model_steps,
                    model_warmup=a.model_warmup, episodes=meta.total_episodes, frames=meta.total_frames,
                    camera=",".join(camera), video=bool(meta.video_keys), device=a.device)
    backends = [b for b in a.video_backends.split(",") if b]
    unavailable = {b: why for b in backends if (why := backend_unavailable(b))}
    workers = [int(w) for w in a.workers.split(",") if w]

    print(f"[model-only] {cfg.model_size} batch {batch} {cfg.variant}", flush=True)
    model_runs = [run_model_only(cfg.model_size, batch, cfg.variant, a)]
    end_to_end = []
    for backend in (b for b in backends if b not in unavailable):
        for w in workers:
            print(f"[end-to-end] {backend}, {w} worker(s), {a.steps} steps", flush=True)
            end_to_end.append(run_end_to_end(flags, a, backend, w, frames_per_step, out))
            print(json.dumps({k: v for k, v in end_to_end[-1].items() if k != "cmd"}), flush=True)
    model_runs.append(run_model_only(cfg.model_size, batch, cfg.variant, a))
    model_fps = statistics.fmean(r["frames_per_s"] for r in model_runs)
    model_only = dict(frames_per_s=model_fps, step_s=frames_per_step / model_fps, runs=model_runs)
    for r in end_to_end:
        if r["ok"]:
            r["pct_of_model_only"] = pct(r["frames_per_s"], model_fps)

    print("[breakdown] per-sample pieces, in this process", flush=True)
    breakdown = {b: breakdowns(a, cfg, b, batch) for b in backends if b not in unavailable}
    result = dict(command=command, date=time.strftime("%Y-%m-%d %H:%M"), commit=git_commit(), machine=machine(),
                  load_average_start=load_start, load_average_end=load_average(), settings=settings,
                  model_only=model_only, end_to_end=end_to_end, unavailable_backends=unavailable,
                  breakdown=breakdown)
    path = Path(a.json) if a.json else out / "pipeline_throughput.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1))
    print(f"[json] {path}")
    return result


if __name__ == "__main__":
    main()
