"""Peak memory of the pretraining stage as the dataset grows: 1x, 4x and 16x, streaming and map-style.

Each run is the real `lerobot-train --policy.type=psg_world_model` in its own child process, with the same steps,
batch, model (tiny) and one DataLoader worker; only the dataset's size changes. The datasets are synthetic
planar-arm image datasets (lerobot_psg/evaluation/planar_arm_data.py, images stored in the parquet files, so the streaming reader
decodes them without torchcodec), written once under --root and reused when present.

Peak RSS is measured three ways while the run lives, polling every --poll seconds:
  tree_peak_mb   the largest sum of VmRSS over lerobot-train and all its descendants seen at one poll
  main_hwm_mb    VmHWM (the kernel's own high-water mark) of the lerobot-train process
  worker_hwm_mb  the largest VmHWM among its descendants (the DataLoader worker)
and ratios are against the same mode's 1x run.

    python benchmarks/data_scaling.py                       # 1x = 25 episodes x 40 frames at 48x64
    python benchmarks/data_scaling.py --scales 1 4 --steps 10 --modes streaming

RSS is not a timing: a shared machine changes how long this takes, not what it records (docs/scaling.md).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def dataset_root(root: Path, scale: int, args) -> Path:
    return root / f"synthetic_{args.base_episodes * scale}x{args.length}_{args.hw}"


def make_dataset(path: Path, episodes: int, args) -> None:
    info = path / "meta" / "info.json"
    if info.is_file() and json.loads(info.read_text()).get("total_episodes") == episodes:
        print(f"[data] {path} present ({episodes} episodes), reused", flush=True)
        return
    if path.exists():
        shutil.rmtree(path)  # a half-written or different dataset
    h, w = (int(x) for x in args.hw.split("x"))
    code = ("import sys; from lerobot_psg.evaluation.planar_arm_data import make_synthetic_dataset; "
            "make_synthetic_dataset(sys.argv[1], num_episodes=int(sys.argv[2]), length=int(sys.argv[3]), "
            "hw=(int(sys.argv[4]), int(sys.argv[5])), seed=int(sys.argv[2]))")
    start = time.time()
    subprocess.run([sys.executable, "-c", code, str(path), str(episodes), str(args.length), str(h), str(w)],
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    print(f"[data] wrote {path} ({episodes} episodes x {args.length} frames) in {time.time() - start:.0f} s",
          flush=True)


def _status_kb(pid: int, field: str) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        pass
    return 0


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            kids = [int(c) for t in Path(f"/proc/{p}/task").iterdir()
                    for c in (t / "children").read_text().split()]
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            kids = []
        out.extend(kids)
        todo.extend(kids)
    return out


def train_cmd(data: Path, out: Path, streaming: bool, args) -> list[str]:
    return [str(Path(sys.executable).parent / "lerobot-train"), "--policy.type=psg_world_model",
            "--dataset.repo_id=local/synthetic_arm", f"--dataset.root={data}",
            f"--dataset.streaming={'true' if streaming else 'false'}", f"--output_dir={out}",
            f"--steps={args.steps}", f"--batch_size={args.batch_size}", f"--num_workers={args.num_workers}",
            "--policy.model_size=tiny", "--policy.frameskip=2", "--policy.sigreg_num_proj=64",
            "--policy.device=cpu", "--policy.push_to_hub=false", "--save_checkpoint=false", "--wandb.enable=false",
            f"--log_freq={args.steps}", "--seed=1000"]


def measure(data: Path, streaming: bool, args) -> dict:
    out = Path(tempfile.mkdtemp(prefix="psg_scaling_")) / "run"
    log = out.parent / "log.txt"
    env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"), HF_HUB_OFFLINE="1",
               WANDB_MODE="disabled")
    start = time.time()
    with open(log, "w") as fh:
        proc = subprocess.Popen(train_cmd(data, out, streaming, args), stdout=fh, stderr=subprocess.STDOUT, env=env)
        tree_peak = main_hwm = worker_hwm = 0
        while proc.poll() is None:
            kids = _descendants(proc.pid)
            tree_peak = max(tree_peak, sum(_status_kb(p, "VmRSS") for p in [proc.pid, *kids]))
            main_hwm = max(main_hwm, _status_kb(proc.pid, "VmHWM"))
            worker_hwm = max([worker_hwm, *(_status_kb(p, "VmHWM") for p in kids)])
            time.sleep(args.poll)
    text = log.read_text()
    ok = proc.returncode == 0 and "End of training" in text
    if not ok:
        print(text[-3000:], file=sys.stderr)
    shutil.rmtree(out.parent, ignore_errors=True)
    return dict(ok=ok, rc=proc.returncode, wall_s=round(time.time() - start, 1), tree_peak_mb=round(tree_peak / 1024, 1),
                main_hwm_mb=round(main_hwm / 1024, 1), worker_hwm_mb=round(worker_hwm / 1024, 1))


def table(rows: list[dict]) -> str:
    lines = ["| mode | scale | episodes | frames | tree peak MB | x 1x | main HWM MB | x 1x | worker HWM MB | x 1x | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    base = {r["mode"]: r for r in rows if r["scale"] == min(x["scale"] for x in rows)}
    for r in rows:
        b = base[r["mode"]]

        def ratio(key):
            return f"{r[key] / b[key]:.3f}" if b[key] else "-"

        lines.append(f"| {r['mode']} | {r['scale']}x | {r['episodes']} | {r['frames']} | {r['tree_peak_mb']} | "
                     f"{ratio('tree_peak_mb')} | {r['main_hwm_mb']} | {ratio('main_hwm_mb')} | "
                     f"{r['worker_hwm_mb']} | {ratio('worker_hwm_mb')} | {r['wall_s']}" + ("" if r["ok"] else " FAILED")
                     + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default=str(REPO / "data" / "scaling"), help="where the datasets are written/reused")
    ap.add_argument("--base_episodes", type=int, default=25, help="episodes at 1x")
    ap.add_argument("--length", type=int, default=40, help="frames per episode")
    ap.add_argument("--hw", default="48x64", help="image height x width")
    ap.add_argument("--scales", type=int, nargs="+", default=[1, 4, 16])
    ap.add_argument("--modes", nargs="+", default=["streaming", "map"], choices=["streaming", "map"])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--batch_size", type=int, default=8)
    ap.add_argument("--num_workers", type=int, default=1, help="streaming needs >= 1 (LeRobot: shards = workers)")
    ap.add_argument("--poll", type=float, default=0.05, help="seconds between /proc samples")
    ap.add_argument("--out", default=str(REPO / "outputs" / "data_scaling.json"))
    args = ap.parse_args()

    root = Path(args.root)
    root.mkdir(parents=True, exist_ok=True)
    for scale in args.scales:
        make_dataset(dataset_root(root, scale, args), args.base_episodes * scale, args)
    rows = []
    for mode in args.modes:
        for scale in args.scales:
            data = dataset_root(root, scale, args)
            r = measure(data, mode == "streaming", args)
            rows.append(dict(mode=mode, scale=scale, episodes=args.base_episodes * scale,
                             frames=args.base_episodes * scale * args.length, dataset=str(data), **r))
            print(json.dumps(rows[-1]), flush=True)
    print(table(rows))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(dict(args=vars(args), rows=rows), indent=1))
    print(f"[done] {args.out}")


if __name__ == "__main__":
    main()
