"""benchmarks/pipeline_throughput.py: LeRobot's log lines parse into step times (warmup left out), the config's
pretraining flags are kept but for the ones the benchmark sets, a backend that cannot load is reported with a reason,
and a tiny run end to end (model-only, one real lerobot-train on a synthetic video dataset, the per-sample breakdown)
writes a JSON with every section filled and a --report section into a temporary file."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))
import pipeline_throughput as pt  # noqa: E402
from lerobot_psg.evaluation.planar_arm_data import make_synthetic_dataset  # noqa: E402

# Two windows of a real lerobot-train log, between tqdm's carriage-return progress bars; the second step count is
# LeRobot's format_big_number (1K), so the step must come from the line's position.
LOG = ("Training:   0%|   | 1/1000 [00:14<6:10:10, 14.82s/step]\rTraining: 50%|  | 500/1000\r"
       "INFO 2026-12-15 00:49:24 ot_train.py:641 step:500 smpl:8K ep:5 epch:0.11 loss:0.499 grdn:0.953 lr:2.5e-04 "
       "updt_s:0.823 data_s:0.159 smp/s:16 fwd:0.099\nTraining: 100%| | 1000/1000\r"
       "INFO 2026-12-15 00:52:06 ot_train.py:641 step:1K smpl:16K ep:16 epch:0.32 loss:0.219 grdn:0.471 lr:4.7e-04 "
       "updt_s:0.771 data_s:0.022 smp/s:20 fwd:0.036\n")


def test_log_windows_and_warmup():
    windows = pt.parse_step_windows(LOG, log_freq=500)
    assert [w["step"] for w in windows] == [500, 1000]
    assert windows[0] == dict(step=500, updt_s=0.823, data_s=0.159)
    timed = pt.step_time(windows, warmup=500, log_freq=500)  # the first window (steps 1-500) is the warmup
    assert timed["windows"] == 1 and timed["steps_timed"] == 500
    assert timed["step_s"] == pytest.approx(0.793)
    assert pt.step_time(windows, warmup=1000, log_freq=500) is None


def test_config_flags_kept_but_the_benchmarks_own():
    config = json.loads(pt.DEFAULT_CONFIG.read_text())
    flags = pt.pretrain_flags(config, ["--policy.model_size=tiny", "--batch_size=4"])
    assert "--policy.model_size=tiny" in flags and "--policy.model_size=cpu" not in flags
    assert pt.flag_value(flags, "batch_size") == "4"
    assert not [f for f in flags if pt.flag_key(f) in pt.OWN_FLAGS]
    replaced = pt.OWN_FLAGS + ("--policy.model_size", "--batch_size")
    kept = [f for f in config["pretrain"] if pt.flag_key(f) not in replaced]
    assert all(f in flags for f in kept)  # the main job's settings, not retyped
    cfg = pt.policy_config(flags)
    assert cfg.model_size == "tiny" and cfg.state_keys == ["observation.state", "observation.environment_state"]


def test_unloadable_backend_has_a_reason():
    assert pt.backend_unavailable("pyav") is None
    assert "unknown video backend" in pt.backend_unavailable("nonsense")
    why = pt.backend_unavailable("torchcodec")
    assert why is None or (why and "\n" not in why)


def test_report_warns_when_the_machine_was_busy(tmp_path):
    result = dict(command="python benchmarks/pipeline_throughput.py", date="2026-12-15 03:00", commit="abc1234",
                  machine=dict(cpu="AMD EPYC", cores=2, cores_usable=2, ram_gib=23.5, python="3.12",
                               omp_num_threads="1"),
                  load_average_start=[2.4, 2.9, 3.1], load_average_end=[2.0, 2.5, 3.0],
                  settings=dict(root="data", repo_id="local/x", config="c.json", flags=["--batch_size=16"],
                                model_size="cpu", variant="psg", batch=16, num_frames=4, steps=80, warmup=20,
                                log_freq=10, model_steps=20, model_warmup=3, episodes=50, frames=15000,
                                camera="observation.images.top", video=True, device="cpu"),
                  model_only=dict(frames_per_s=138.0, step_s=64 / 138.0, runs=[dict(frames_per_s=138.0)]),
                  end_to_end=[dict(backend="pyav", workers=1, ok=True, rc=0, updt_s=0.5, data_s=0.1, step_s=0.6,
                                   frames_per_s=64 / 0.6, pct_of_model_only=100 * 64 / 0.6 / 138.0)],
                  unavailable_backends={"torchcodec": "RuntimeError: Could not load libtorchcodec"}, breakdown={})
    md = tmp_path / "scaling.md"
    md.write_text("# Data at scale\n\nhand-written text\n")
    pt.write_section(pt.SECTION, "End-to-end pretraining throughput", pt.report_body(result), md)
    text = md.read_text()
    assert text.startswith("# Data at scale\n\nhand-written text\n")
    assert "<!-- pipeline_throughput:begin -->" in text and "<!-- pipeline_throughput:end -->" in text
    assert "**Warning: load average 2.4 at start" in text and "not timings" in text
    assert "| lerobot-train pyav | 1 | 0.500 | 0.100 | 0.600 | 106.7 | 77.3 |" in text
    assert "torchcodec unavailable: RuntimeError" in text and "goal 90%: not met" in text
    result["load_average_start"] = [0.3, 0.4, 0.5]
    pt.write_section(pt.SECTION, "End-to-end pretraining throughput", pt.report_body(result), md)
    assert "Warning" not in md.read_text() and md.read_text().count("pipeline_throughput:begin") == 1


@pytest.fixture(scope="module")
def video_dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data") / "synthetic_arm_video"
    make_synthetic_dataset(root, num_episodes=3, length=30, use_videos=True)
    return root


def test_tiny_run_end_to_end(video_dataset, tmp_path):
    out, md = tmp_path / "out", tmp_path / "scaling.md"
    cmd = [sys.executable, str(REPO / "benchmarks" / "pipeline_throughput.py"), f"--root={video_dataset}",
           "--repo_id=local/synthetic_arm", "--workers=1", "--steps=6", "--warmup=2", "--log_freq=2",
           "--model_steps=2", "--model_warmup=1", "--samples=4", f"--out={out}", f"--json={out / 'r.json'}",
           f"--report={md}",
           # lerobot-train flags replacing the main job's: a tiny model on the synthetic arm's keys
           "--policy.model_size=tiny", "--policy.frameskip=2", "--policy.sigreg_num_proj=64",
           "--policy.state_keys=[observation.state]", "--batch_size=4"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=REPO)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads((out / "r.json").read_text())
    assert result["settings"]["batch"] == 4 and result["settings"]["video"]
    assert result["model_only"]["frames_per_s"] > 0 and len(result["model_only"]["runs"]) == 2
    # One run per backend that loads here (torchcodec only where a system FFmpeg is installed).
    runs = {r["backend"]: r for r in result["end_to_end"]}
    assert set(runs) == {"pyav", "torchcodec"} - set(result["unavailable_backends"])
    run = runs["pyav"]
    assert run["ok"] and run["workers"] == 1
    assert run["windows"] == 2 and run["updt_s"] > 0 and run["step_s"] > 0 and run["frames_per_s"] > 0
    assert run["pct_of_model_only"] == pytest.approx(100 * run["frames_per_s"] / result["model_only"]["frames_per_s"])
    assert "--policy.model_size=tiny" in run["cmd"] and "--dataset.video_backend=pyav" in run["cmd"]
    modes = result["breakdown"]["pyav"]
    preloaded, plugin, every = modes["preloaded"], modes["plugin"], modes["every_observation"]
    # By default LeRobot windows the camera alone (the policy builds the state and action windows from memory);
    # without the preload the plugin's keys: camera, state key, action; LeRobot's rule adds observation.ee_pos.
    assert preloaded["windowed_keys"] == ["observation.images.top"] and not preloaded["hf_query_ms"]
    assert preloaded["preload_ms"] > 0
    assert preloaded["batch_ms"] == pytest.approx(4 * (preloaded["sample_ms"] + preloaded["preload_ms"])
                                                  + preloaded["collate_ms"])
    assert plugin["windowed_keys"] == ["action", "observation.images.top", "observation.state"]
    assert set(every["windowed_keys"]) - set(plugin["windowed_keys"]) == {"observation.ee_pos"}
    for mode in (preloaded, plugin, every):
        assert all(mode[k] > 0 for k in ("row_ms", "video_ms", "timestamps_ms", "sample_ms", "collate_ms"))
        assert all(v > 0 for v in mode["hf_query_ms"].values()) and "observation.images.top" not in mode["hf_query_ms"]
    assert "observation.ee_pos" in every["hf_query_ms"] and "observation.ee_pos" not in plugin["hf_query_ms"]
    torchcodec = result["unavailable_backends"].get("torchcodec")
    assert torchcodec or "torchcodec" in result["breakdown"]
    text = md.read_text()
    assert "<!-- pipeline_throughput:begin -->" in text and "% of model-only" in text
    assert "| lerobot-train pyav | 1 |" in text and "| video decode |" in text and result["command"] in text
    assert "| state and action windows from memory (in the training process) | " in text


def test_optimizer_step_benchmark_times_both_adamw_kernels_from_the_same_weights(tmp_path):
    """benchmarks/optimizer_step.py on a tiny head: a row per AdamW kernel in alternating order, the default the
    baseline, and one step of each from the same weights gives the same weights up to float rounding."""
    out = subprocess.run([sys.executable, str(REPO / "benchmarks" / "optimizer_step.py"), "--in_dim=24",
                          "--hidden_dim=16", "--num_blocks=1", "--chunk_size=2", "--action_dim=3", "--batch_size=4",
                          "--steps=3", "--warmup=1", f"--json={tmp_path / 'out.json'}"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads((tmp_path / "out.json").read_text())
    assert [r["optimizer"] for r in result["runs"]] == ["default", "fused", "fused", "default"]
    assert [s["optimizer"] for s in result["summary"]] == ["default", "fused"]
    assert result["summary"][0]["ratio"] == 1.0 and result["summary"][1]["ratio"] > 0
    assert 0 <= result["max_weight_difference"] < 1e-5
    assert "| fused | 2 |" in out.stdout
