"""Helper of examples/gpu_check.sh: derive the shortened preset, then read the run's logs into one summary.

    python benchmarks/gpu_check.py preset --base configs/policy/aloha_transfer_cube_gpu.json --out preset.json \
        --set pretrain.--log_freq=25 --set record.num_workers=2 --set record.image_size=64x64
    python benchmarks/gpu_check.py summary --run /tmp/gpu_check_run --preset preset.json --mem gpu_mem.csv \
        --out gpu_check.json

`preset` reads the base preset (never a copy of its values) and changes only what each --set names:
`record.<key>=<value>` (a JSON value, or HxW for image_size), `<stage>.--<flag>=<value>` for the flag lists
pretrain, train, eval (replaced where the flag is there, added where not), `device=<value>`.

`summary` reads what examples/aloha_transfer_cube.py left in --run (timings.json, pretrain.log, train.log,
eval/eval_info.json, data/meta/psg_recording.json) and the nvidia-smi samples in --mem, and prints: the success
rate over the eval episodes, the pretraining and policy-training throughput (LeRobot's own per-step times from the
log lines, the first window left out as warm-up, and the whole stage's steps over its wall time), and the peak GPU
memory. Stages that did not finish are reported as missing, so a run cut short still reports what it measured.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import time
from datetime import datetime
from pathlib import Path

from lerobot_psg.recipe import flag_value, override

STAGES = ("pretrain", "train", "eval")
OUTPUT_DIRS = {"pretrain": "world_model", "train": "policy"}  # examples/aloha_transfer_cube.py's --output_dir per stage
# LeRobot's training log line: "step:200 smpl:13K ep:43 epch:0.85 loss:0.123 ... updt_s:0.050 data_s:0.010 smp/s:..."
LOG_LINE = re.compile(r"step:(\S+) .*?updt_s:(\d+(?:\.\d+)?) data_s:(\d+(?:\.\d+)?)")


# --- preset -------------------------------------------------------------------------------------------------------
def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def derive_preset(base: dict, sets: list[str]) -> dict:
    preset = json.loads(json.dumps(base))
    for item in sets:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set {item!r}: expected KEY=VALUE")
        section, _, name = key.partition(".")
        if section == "device" and not name:
            preset["device"] = value
        elif section == "record" and name:
            if name == "image_size":
                h, _, w = value.lower().partition("x")
                preset["record"][name] = [int(h), int(w or h)]
            else:
                preset["record"][name] = _value(value)
        elif section in STAGES and name.startswith("--"):
            preset[section] = override(preset[section], name[2:], value)
        else:
            raise SystemExit(f"--set {item!r}: KEY is record.<key>, pretrain|train|eval.--<flag> or device")
    preset["description"] = f"gpu_check: {', '.join(sets) or 'no change'} on top of: {base.get('description', '')}"
    return preset


# --- summary ------------------------------------------------------------------------------------------------------
def step_windows(log: Path) -> list[tuple[float, float]]:
    """(updt_s, data_s) of each LeRobot log line, oldest first: each is the mean over the log_freq steps before it."""
    if not log.is_file():
        return []
    text = log.read_text(errors="replace")
    return [(float(m[2]), float(m[3])) for line in re.split(r"[\r\n]", text) if (m := LOG_LINE.search(line))]


def train_throughput(run: Path, stage: str, flags: list[str], seconds: float | None, frames_per_sample: int) -> dict:
    """Per-step time from LeRobot's log windows (the first, with the warm-up, left out where there are more), and
    steps over the stage's wall time (process start, data loading and checkpoints included)."""
    windows = step_windows(run / f"{stage}.log") + step_windows(run / f"{stage}.resumed.log")
    batch = int(flag_value(flags, "batch_size", 8))
    # The steps that ran: the last checkpoint's step (LeRobot names the folders by step; the preset's --steps is
    # overridden on aloha_transfer_cube.py's command line), else None.
    last = run / OUTPUT_DIRS[stage] / "checkpoints" / "last"
    steps = int(last.resolve().name) if (last / "pretrained_model").is_dir() else None
    log_freq = int(flag_value(flags, "log_freq", 200))
    out = dict(batch_size=batch, steps=steps, log_freq=log_freq, frames_per_sample=frames_per_sample,
               log_windows=len(windows), stage_seconds=seconds)
    kept = windows[1:] if len(windows) > 1 else windows
    if kept:
        updt = statistics.fmean(w[0] for w in kept)
        data = statistics.fmean(w[1] for w in kept)
        step_s = updt + data
        out.update(windows_timed=len(kept), updt_s=round(updt, 4), data_s=round(data, 4), step_s=round(step_s, 4),
                   steps_per_s=round(1 / step_s, 2) if step_s > 0 else None,
                   samples_per_s=round(batch / step_s, 1) if step_s > 0 else None,
                   frames_per_s=round(batch * frames_per_sample / step_s, 1) if step_s > 0 else None)
    if seconds and steps:
        out["wall_steps_per_s"] = round(steps / seconds, 2)
    return out


def _mem_samples(mem: Path) -> list[tuple[float, float]]:
    """(unix time, MiB used) from `nvidia-smi --query-gpu=timestamp,memory.used --format=csv,noheader,nounits`."""
    samples = []
    if not mem.is_file():
        return samples
    for line in mem.read_text(errors="replace").splitlines():
        parts = [p.strip() for p in line.split(",")]
        if len(parts) < 2:
            continue
        try:
            t = datetime.strptime(parts[0], "%Y/%m/%d %H:%M:%S.%f").timestamp()
            samples.append((t, float(parts[1])))
        except ValueError:
            continue
    return samples


def gpu_memory(mem: Path, run: Path, timings: dict) -> dict | None:
    """Peak memory.used over the run, and per stage: a stage's window ends at its log's last write and starts its
    duration (timings.json) earlier."""
    samples = _mem_samples(mem)
    if not samples:
        return None
    out = dict(samples=len(samples), baseline_mib=samples[0][1], peak_mib=max(m for _, m in samples))
    for stage, seconds in timings.items():
        log = run / f"{stage.split(' ')[0]}.log"
        if not log.is_file():
            continue
        end = log.stat().st_mtime
        inside = [m for t, m in samples if end - seconds <= t <= end + 0.5]
        if inside:
            out[f"{stage}_peak_mib"] = max(inside)
    return out


def summarize(run: Path, preset: dict, mem: Path, extra: dict) -> dict:
    timings = json.loads((run / "timings.json").read_text()) if (run / "timings.json").is_file() else {}
    s = dict(date=time.strftime("%Y-%m-%d %H:%M:%S"), run=str(run), **extra, stage_seconds=timings)
    rec = run / "data" / "meta" / "psg_recording.json"
    if rec.is_file():
        r = json.loads(rec.read_text())
        s["record"] = dict(episodes=r["num_episodes"], attempts=r["attempts"], image_hw=r["image_hw"],
                           seconds=timings.get("record"), workers=preset["record"].get("num_workers", 1))
    num_frames = int(flag_value(preset["pretrain"], "policy.num_frames", 1))
    s["pretrain"] = train_throughput(run, "pretrain", preset["pretrain"], timings.get("pretrain"), num_frames)
    s["train"] = train_throughput(run, "train", preset["train"], timings.get("train"), 1)
    info = run / "eval" / "eval_info.json"
    if info.is_file():
        overall = json.loads(info.read_text())["overall"]
        s["eval"] = dict(success_rate=overall["pc_success"] / 100, episodes=overall["n_episodes"],
                         avg_max_reward=overall.get("avg_max_reward"), eval_s=overall.get("eval_s"),
                         seconds=timings.get("eval"))
    s["gpu_memory"] = gpu_memory(mem, run, timings)
    return s


def report(s: dict) -> str:
    lines = ["", "=== gpu_check summary ==="]
    if s.get("gpu"):
        lines.append(f"device: {s['gpu']}")
    lines.append("stage seconds: " + (", ".join(f"{k} {v:.0f}" for k, v in s["stage_seconds"].items()) or "none"))
    if "record" in s:
        r = s["record"]
        lines.append(f"record: {r['episodes']} episodes ({r['attempts']} attempts) at {r['image_hw'][0]}x"
                     f"{r['image_hw'][1]} with {r['workers']} workers in {r['seconds']} s")
    for stage, what in (("pretrain", "pretraining throughput"), ("train", "policy training throughput")):
        t = s[stage]
        if "step_s" in t:
            lines.append(f"{what}: {t['steps_per_s']} steps/s, {t['samples_per_s']} samples/s"
                         + (f", {t['frames_per_s']} frames/s" if t["frames_per_sample"] > 1 else "")
                         + f" (batch {t['batch_size']}; LeRobot's updt_s {t['updt_s']} + data_s {t['data_s']} over "
                           f"{t['windows_timed']} log windows of {t['log_freq']} steps)"
                         + (f"; whole stage {t['wall_steps_per_s']} steps/s" if "wall_steps_per_s" in t else ""))
        else:
            lines.append(f"{what}: not measured ({t['log_windows']} log lines in {stage}.log)")
    if "eval" in s:
        e = s["eval"]
        lines.append(f"success rate: {e['success_rate'] * 100:.1f}% over {e['episodes']} eval episodes "
                     f"(mean max reward {e['avg_max_reward']})")
    else:
        lines.append("success rate: not measured (no eval/eval_info.json)")
    m = s.get("gpu_memory")
    if m:
        per_stage = ", ".join(f"{k.removesuffix('_peak_mib')} {v:.0f}" for k, v in m.items() if k.endswith("_peak_mib")
                              and k != "peak_mib")
        lines.append(f"peak GPU memory (nvidia-smi memory.used, whole GPU): {m['peak_mib']:.0f} MiB, "
                     f"{m['peak_mib'] - m['baseline_mib']:.0f} MiB over the idle {m['baseline_mib']:.0f} MiB"
                     + (f"; per stage (MiB): {per_stage}" if per_stage else ""))
    else:
        lines.append("peak GPU memory: not measured (no nvidia-smi samples)")
    if s.get("exit_code") not in (None, 0):
        lines.append(f"RUN DID NOT FINISH: exit code {s['exit_code']}" + (" (time limit)" if s["exit_code"] == 124
                                                                            else ""))
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    pp = sub.add_parser("preset")
    pp.add_argument("--base", type=Path, required=True)
    pp.add_argument("--out", type=Path, required=True)
    pp.add_argument("--set", action="append", default=[], help="KEY=VALUE (repeatable)")
    ps = sub.add_parser("summary")
    ps.add_argument("--run", type=Path, required=True)
    ps.add_argument("--preset", type=Path, required=True)
    ps.add_argument("--mem", type=Path, default=Path("/nonexistent"))
    ps.add_argument("--out", type=Path, required=True)
    ps.add_argument("--exit_code", type=int, default=None)
    ps.add_argument("--gpu", default="", help="the nvidia-smi line, echoed into the summary")
    ps.add_argument("--extra", default="{}", help="a JSON object merged into the summary (sizes, estimates)")
    a = p.parse_args()
    if a.cmd == "preset":
        preset = derive_preset(json.loads(a.base.read_text()), a.set)
        a.out.write_text(json.dumps(preset, indent=2) + "\n")
        return
    preset = json.loads(a.preset.read_text())
    s = summarize(a.run, preset, a.mem, dict(gpu=a.gpu, exit_code=a.exit_code, **json.loads(a.extra)))
    a.out.write_text(json.dumps(s, indent=2) + "\n")
    print(report(s))


if __name__ == "__main__":
    main()
