"""benchmarks/gpu_check.py, the helper of examples/gpu_check.sh: the shortened preset changes only what is named,
and the summary reads LeRobot's log windows, the checkpoints, eval_info.json and nvidia-smi samples correctly."""

import json
import os
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))
import gpu_check  # noqa: E402

GPU_PRESET = REPO / "configs" / "policy" / "aloha_transfer_cube_gpu.json"


def test_the_shortened_preset_changes_only_what_is_named():
    base = json.loads(GPU_PRESET.read_text())
    preset = gpu_check.derive_preset(base, ["pretrain.--steps=500", "record.image_size=64x96", "device=cpu",
                                            "train.--new_flag=1"])
    assert preset["record"]["image_size"] == [64, 96] and preset["device"] == "cpu"
    assert [f for f in preset["pretrain"] if f.startswith("--steps=")] == ["--steps=500"]
    assert "--new_flag=1" in preset["train"]
    for stage in ("pretrain", "train", "eval"):  # every other flag as in the preset file, in its order
        named = ("--steps=", "--new_flag=")
        assert [f for f in preset[stage] if not f.startswith(named)] == \
               [f for f in base[stage] if not f.startswith(named)]
    assert json.loads(GPU_PRESET.read_text()) == base  # the base is never changed
    for bad in ("pretrain.--steps", "optimizer.lr=1", "train.steps=5"):
        with pytest.raises(SystemExit):
            gpu_check.derive_preset(base, [bad])


def _log_line(step, updt, data):
    return f"INFO 2026-12-15 07:00:00 ot_train.py:641 step:{step} smpl:1K ep:1 epch:0.1 loss:0.5 updt_s:{updt} " \
           f"data_s:{data} smp/s:10\n"


def test_the_summary_reads_throughput_success_and_peak_memory(tmp_path):
    run = tmp_path / "run"
    preset = gpu_check.derive_preset(json.loads(GPU_PRESET.read_text()),
                                     ["pretrain.--batch_size=8", "train.--batch_size=4"])
    (run / "eval").mkdir(parents=True)
    (run / "timings.json").write_text(json.dumps({"pretrain": 100.0, "train": 40.0, "eval": 10.0}))
    # The first window (warm-up) is left out: 0.3 + 0.2 s per step afterwards.
    (run / "pretrain.log").write_text("Training: 10%|\r" + _log_line(25, 2.0, 1.0) + _log_line(50, 0.3, 0.2)
                                      + _log_line(75, 0.3, 0.2))
    (run / "train.log").write_text(_log_line(10, 0.1, 0.0))
    for stage, steps in (("world_model", 500), ("policy", 200)):
        ckpt = run / stage / "checkpoints"
        (ckpt / f"{steps:06d}" / "pretrained_model").mkdir(parents=True)
        os.symlink(f"{steps:06d}", ckpt / "last")
    (run / "eval" / "eval_info.json").write_text(json.dumps({"overall": {"pc_success": 30.0, "n_episodes": 10,
                                                                          "avg_max_reward": 2.5}}))
    now = time.time()
    mem = tmp_path / "gpu_mem.csv"
    stamp = lambda t: time.strftime("%Y/%m/%d %H:%M:%S", time.localtime(t)) + ".000"  # noqa: E731
    mem.write_text("".join(f"{stamp(now - 5 + i)}, {mib}\n" for i, mib in enumerate([500, 9000, 12000, 700])))
    s = gpu_check.summarize(run, preset, mem, {})
    num_frames = int(gpu_check.flag_value(preset["pretrain"], "policy.num_frames", 1))
    assert s["pretrain"]["steps_per_s"] == pytest.approx(2.0)
    assert s["pretrain"]["frames_per_s"] == pytest.approx(8 * num_frames * 2.0)
    assert s["pretrain"]["steps"] == 500 and s["pretrain"]["wall_steps_per_s"] == pytest.approx(5.0)
    assert s["train"]["steps_per_s"] == pytest.approx(10.0) and s["train"]["samples_per_s"] == pytest.approx(40.0)
    assert s["eval"]["success_rate"] == pytest.approx(0.3) and s["eval"]["episodes"] == 10
    assert s["gpu_memory"]["peak_mib"] == 12000 and s["gpu_memory"]["baseline_mib"] == 500
    text = gpu_check.report(s)
    assert "30.0%" in text and "12000" in text.replace(",", "")


def test_a_run_cut_short_reports_what_it_measured(tmp_path):
    preset = json.loads(GPU_PRESET.read_text())
    s = gpu_check.summarize(tmp_path, preset, tmp_path / "none.csv", {})
    assert "eval" not in s and s["gpu_memory"] is None and s["pretrain"]["log_windows"] == 0
    gpu_check.report(s)  # prints the missing stages instead of failing
