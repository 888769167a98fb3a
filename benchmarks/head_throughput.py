"""The psg_jepa head's training step on a frozen encoder's encoded dataset, per DataLoader worker count and OpenMP
thread count of the training process, side by side.

    python benchmarks/head_throughput.py --encoded <lerobot-psg-encode dataset> --encoder <its encoder checkpoint>
    python benchmarks/head_throughput.py ... --preset configs/policy/aloha_transfer_cube_frozen_labelfree.json \\
        --workers 0,1 --rounds 2 --steps 300 --json out.json
    python benchmarks/head_throughput.py ... --workers 1 --threads 1,2     # the training process's OMP_NUM_THREADS

Each run is the real `lerobot-train --policy.type=psg_jepa` with the preset's "train" flags (the head on the preloaded
encoder outputs: `--policy.preload_encoded=true`), only --steps, --num_workers, --log_freq and the checkpoint saving
replaced, and the readout the encoded dataset was written with. The step time is LeRobot's own updt_s + data_s (each
log line the mean over --log_freq steps) over the windows after --warmup steps (pipeline_throughput.step_time). The
settings (every --workers count with every --threads count) run in turn, --rounds times, in alternating order
(a, b, b, a, ...), so that a neighbour that comes or goes shows as a spread; the ratio is against the first setting.

Why: with the encoder outputs preloaded, a LeRobot dataset row still carries them (3200 values for cls_pixels), and
turning that row into tensors is about a third of a step when the main process does it (num_workers=0). A worker
process does it beside the step, on a core of its own. With one worker the step is the head's matrix products on one
thread (OMP_NUM_THREADS=1, the CPU runs' setting), and the worker leaves most of the second core idle: --threads
measures what a second thread of the training process gains there. Timings need an idle machine: the busy cores
before each run are recorded, and a run that started with more than 0.5 busy cores is flagged.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pipeline_throughput import parse_step_windows, step_time
from results_section import REPO, busy_cores, git_commit, machine

from lerobot_psg.policy.encoded_dataset import readout_flags
from lerobot_psg.policy.encoded_format import read_encoded_meta

BIN = Path(sys.executable).parent
PRESET = REPO / "configs" / "policy" / "aloha_transfer_cube_frozen_labelfree.json"
REPLACED = ("--steps=", "--num_workers=", "--log_freq=", "--save_freq=", "--save_checkpoint=")
LOSS = re.compile(r" loss:(\S+)")  # LeRobot's log line: the mean training loss over the window


def train_cmd(preset: dict, encoded: Path, encoder: str, workers: int, steps: int, log_freq: int, out: Path) -> list:
    meta = read_encoded_meta(encoded)
    if not meta:
        raise SystemExit(f"{encoded} has no meta/psg_encoded.json: pass a dataset written by lerobot-psg-encode")
    # The readout the dataset was encoded with (its keys are readout_flags' "encode" section keys).
    _, policy_flags = readout_flags({k: meta[k] for k in ("visual_readout", "thumbnail_size") if k in meta})
    flags = [f for f in preset["train"] if not f.startswith(REPLACED)]
    return [BIN / "lerobot-train", "--policy.type=psg_jepa", f"--policy.encoder_path={encoder}",
            "--dataset.repo_id=local/encoded", f"--dataset.root={encoded}", *flags, *policy_flags,
            f"--steps={steps}", f"--num_workers={workers}", f"--log_freq={log_freq}", "--save_checkpoint=false",
            "--policy.device=cpu", "--wandb.enable=false", f"--output_dir={out}"]


def run_once(cmd: list, log: Path, threads: int) -> str:
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), HF_HUB_OFFLINE="1")
    proc = subprocess.run([str(c) for c in cmd], env=env, capture_output=True, text=True)
    log.write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        raise SystemExit(f"lerobot-train failed (exit {proc.returncode}); see {log}:\n{proc.stderr[-2000:]}")
    return proc.stdout + proc.stderr


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--encoded", type=Path, required=True, help="a lerobot-psg-encode dataset")
    p.add_argument("--encoder", required=True, help="the psg_world_model checkpoint it was encoded with")
    p.add_argument("--preset", type=Path, default=PRESET, help="its 'train' flags are the head's")
    p.add_argument("--workers", default="0,1", help="comma-separated --num_workers values; the first is the baseline")
    p.add_argument("--threads", default="1", help="comma-separated OMP_NUM_THREADS values of the training process")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--warmup", type=int, default=100)
    p.add_argument("--log_freq", type=int, default=50)
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    a = p.parse_args()
    preset = json.loads(a.preset.read_text())
    settings = [(int(w), int(t)) for w in a.workers.split(",") for t in a.threads.split(",")]
    order = [s for r in range(a.rounds) for s in (settings if r % 2 == 0 else settings[::-1])]
    runs = []
    with tempfile.TemporaryDirectory(prefix="psg_head_") as tmp:
        for i, (workers, threads) in enumerate(order):
            busy = busy_cores()
            t0 = time.time()
            text = run_once(train_cmd(preset, a.encoded.resolve(), a.encoder, workers, a.steps, a.log_freq,
                                      Path(tmp) / f"run{i}"), Path(tmp) / f"run{i}.log", threads)
            timed = step_time(parse_step_windows(text, a.log_freq), a.warmup, a.log_freq)
            if timed is None:
                raise SystemExit(f"no LeRobot log window after {a.warmup} steps: raise --steps or lower --warmup")
            # The worker only fetches what the sampler names: the same batches, so the same losses (to the 3
            # decimals LeRobot logs; a second thread may reorder a sum's last bits).
            runs.append({"workers": workers, "threads": threads, "busy_cores_at_start": busy,
                         "wall_s": round(time.time() - t0, 1), "losses": LOSS.findall(text), **timed})
            print(f"[head_throughput] num_workers={workers}, threads={threads}: step {timed['step_s']:.3f} s (updt_s "
                  f"{timed['updt_s']:.3f}, data_s {timed['data_s']:.3f}), {busy} cores busy before", flush=True)
    of = {s: [r for r in runs if (r["workers"], r["threads"]) == s] for s in settings}
    base = statistics.fmean(r["step_s"] for r in of[settings[0]])
    print(f"\nMachine: {json.dumps(machine())}; commit {git_commit()}; {time.strftime('%Y-%m-%d %H:%M')}; "
          f"{a.steps} steps per run, timed after {a.warmup}; preset {a.preset.name}; {a.encoded}")
    print("| num_workers | threads | runs | step s (mean, min-max) | updt_s | data_s | steps/s | ratio to "
          f"num_workers={settings[0][0]}, threads={settings[0][1]} | busy cores before (max) |")
    print("|---|---|---|---|---|---|---|---|---|")
    summary = []
    for (w, t), rs in of.items():
        step = statistics.fmean(r["step_s"] for r in rs)
        row = {"workers": w, "threads": t, "runs": len(rs), "step_s": step,
               "updt_s": statistics.fmean(r["updt_s"] for r in rs),
               "data_s": statistics.fmean(r["data_s"] for r in rs), "ratio": base / step,
               "busy_cores": max((r["busy_cores_at_start"] or 0) for r in rs)}
        summary.append(row)
        flag = " (**not idle**)" if row["busy_cores"] > 0.5 else ""
        print(f"| {w} | {t} | {len(rs)} | {step:.3f} ({min(r['step_s'] for r in rs):.3f}-"
              f"{max(r['step_s'] for r in rs):.3f}) | {row['updt_s']:.3f} | {row['data_s']:.3f} | {1 / step:.2f} | "
              f"{row['ratio']:.2f}x | {row['busy_cores']:.1f}{flag} |")
    for t in dict.fromkeys(t for _, t in settings):
        rs = [r for r in runs if r["threads"] == t]
        same = all(r["losses"] == rs[0]["losses"] for r in rs)
        print(f"threads={t}: logged losses {'the same' if same else '**not the same**'} in every run "
              f"({', '.join(rs[0]['losses'])}).")
    if a.json:
        a.json.write_text(json.dumps({"machine": machine(), "commit": git_commit(), "runs": runs,
                                      "summary": summary}, indent=2))


if __name__ == "__main__":
    main()
