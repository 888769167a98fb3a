"""benchmarks/policy_vs_act.py: demos that recorded observation.environment_state (the true object pose, a training
label for psg_jepa) reach ACT as LeRobot's own copy without it: the same episodes, frames, actions and images, an ACT
built on it has no env-state input and ignores one handed to it; the copy is made once, reused only when complete
and current. Also the checks on the demos, the state keys of pretraining and the report's sentence."""

import filecmp
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from lerobot_psg.evaluation.planar_arm_data import make_synthetic_dataset

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))

import policy_vs_act as pva  # noqa: E402
import runner  # noqa: E402
from runner import Sitting, StageLog, new_invocation, read_invocations, read_stage_log, unit_lock  # noqa: E402

ENV_STATE = pva.ENV_STATE


@pytest.fixture(scope="module", params=[False, True], ids=["images", "video"])
def demos(request, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("demos") / "env_state_demos"
    make_synthetic_dataset(root, num_episodes=3, length=12, repo_id=pva.REPO_ID, env_state=True,
                           use_videos=request.param)
    return root


def frames(root: Path) -> pd.DataFrame:
    return pd.concat([pd.read_parquet(p) for p in sorted((root / "data").glob("*/*.parquet"))], ignore_index=True)


def test_act_view_is_the_same_demos_without_the_env_state(demos, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    view = pva.act_demos(demos, tmp_path)
    assert view == tmp_path / "act_demos" and not (tmp_path / "act_demos.partial").exists()
    src_info, info = (json.loads((r / "meta" / "info.json").read_text()) for r in (demos, view))
    assert ENV_STATE in src_info["features"] and ENV_STATE not in info["features"]
    assert info["features"] == {k: v for k, v in src_info["features"].items() if k != ENV_STATE}
    assert (info["total_episodes"], info["total_frames"]) == (src_info["total_episodes"], src_info["total_frames"])
    assert ENV_STATE not in json.loads((view / "meta" / "stats.json").read_text())

    src, new = frames(demos), frames(view)
    assert ENV_STATE in src.columns and ENV_STATE not in new.columns
    assert list(new.columns) == [c for c in src.columns if c != ENV_STATE]
    for col in ("episode_index", "frame_index", "index", "timestamp", "task_index", "action", "observation.state"):
        np.testing.assert_array_equal(np.stack(new[col]), np.stack(src[col]), err_msg=col)
    camera = "observation.images.top"
    if src_info["features"][camera]["dtype"] == "video":  # copied, not re-encoded
        (video,) = sorted((demos / "videos").rglob("*.mp4"))
        assert filecmp.cmp(video, view / video.relative_to(demos), shallow=False)
    else:  # the same encoded frames
        assert [im["bytes"] for im in new[camera]] == [im["bytes"] for im in src[camera]]

    # As ACT's lerobot-train reads it: an episode subset, decoded images equal to the demos'
    subset = [0, 2]
    a, b = (LeRobotDataset(pva.REPO_ID, root=r, episodes=subset) for r in (demos, view))
    assert len(a) == len(b) == 24 and ENV_STATE not in b[0]
    for i in (0, 13, 23):
        assert b[i]["episode_index"] == a[i]["episode_index"] and b[i]["frame_index"] == a[i]["frame_index"]
        torch.testing.assert_close(b[i][camera], a[i][camera])
        torch.testing.assert_close(b[i]["action"], a[i]["action"])


def test_act_on_the_view_neither_has_nor_reads_the_env_state(demos, tmp_path):
    """lerobot-train builds ACT's inputs from the dataset's features; at eval its preprocessor passes extra keys
    through and its model reads the env state only when its config has it as an input feature."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    view = pva.act_demos(demos, tmp_path)
    torch.manual_seed(0)
    on_demos = make_policy(ACTConfig(pretrained_backbone_weights=None, device="cpu"),
                           ds_meta=LeRobotDataset(pva.REPO_ID, root=demos).meta)
    assert on_demos.config.env_state_feature is not None  # why ACT needs the copy
    ds = LeRobotDataset(pva.REPO_ID, root=view)
    cfg = ACTConfig(pretrained_backbone_weights=None, device="cpu")
    policy = make_policy(cfg, ds_meta=ds.meta).eval()
    assert cfg.env_state_feature is None and ENV_STATE not in cfg.input_features
    pre, _ = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    frame = LeRobotDataset(pva.REPO_ID, root=demos)[5]
    frame = {k: v for k, v in frame.items() if k.startswith("observation.")}
    assert ENV_STATE in frame
    actions = []
    for obs in (frame, {k: v for k, v in frame.items() if k != ENV_STATE}):
        policy.reset()
        with torch.no_grad():
            actions.append(policy.select_action(pre(dict(obs))))
    torch.testing.assert_close(actions[0], actions[1])


def test_a_complete_copy_is_reused_and_a_partial_one_is_not(demos, tmp_path, monkeypatch):
    import lerobot.datasets.dataset_tools as tools

    real = tools.remove_feature
    view = pva.act_demos(demos, tmp_path)
    marker = view / "act_demos.json"
    built = marker.stat().st_mtime_ns

    def refuse(*a, **k):
        raise AssertionError("rebuilt a complete, current copy")

    monkeypatch.setattr(tools, "remove_feature", refuse)
    assert pva.act_demos(demos, tmp_path) == view and marker.stat().st_mtime_ns == built

    calls = []

    def counted(*a, **k):
        calls.append(k["output_dir"])
        return real(*a, **k)

    monkeypatch.setattr(tools, "remove_feature", counted)
    # a copy without its stamp (written last, before the rename): e.g. one that lost files
    next((view / "data").rglob("*.parquet")).unlink()
    marker.unlink()
    assert pva.act_demos(demos, tmp_path) == view and len(calls) == 1
    assert marker.is_file() and len(frames(view)) == len(frames(demos))

    # a build killed half-way leaves only the temporary folder, which the next build replaces
    def killed(*a, **k):
        real(*a, **k)
        raise KeyboardInterrupt

    monkeypatch.setattr(tools, "remove_feature", killed)
    import shutil

    shutil.rmtree(view)
    with pytest.raises(KeyboardInterrupt):
        pva.act_demos(demos, tmp_path)
    assert not view.exists() and (tmp_path / "act_demos.partial").exists()
    monkeypatch.setattr(tools, "remove_feature", counted)
    assert pva.act_demos(demos, tmp_path) == view and len(calls) == 2
    assert not (tmp_path / "act_demos.partial").exists() and marker.is_file()

    # a copy of demos that changed since (another file, same path) is made again
    stamp = json.loads(marker.read_text())
    stamp["files"]["meta/info.json"][1] -= 1
    marker.write_text(json.dumps(stamp))
    assert pva.act_demos(demos, tmp_path) == view and len(calls) == 3


def test_demos_without_env_state_are_acts_as_they_are(synthetic_dataset_no_state, tmp_path):
    assert pva.act_demos(synthetic_dataset_no_state, tmp_path) == synthetic_dataset_no_state
    assert not (tmp_path / "act_demos").exists()


def test_check_demos_and_pretraining_state_keys(demos, synthetic_dataset_no_state):
    preset = {"train": ["--policy.env_state=estimate"]}
    pva.check_demos(demos, ["psg", "act"], preset, episodes=3)  # the label only: allowed, ACT gets the copy
    with pytest.raises(SystemExit, match="has 3 episodes"):
        pva.check_demos(demos, ["act"], preset, episodes=4)
    with pytest.raises(SystemExit, match=r"as an input \(--policy.env_state=input\): a privileged input"):
        pva.check_demos(demos, ["psg"], {"train": ["--policy.env_state=input"]}, episodes=3)
    with pytest.raises(SystemExit, match=r"--policy.env_state=estimate learns .* has none: record them with it"):
        pva.check_demos(synthetic_dataset_no_state, ["psg"], preset, episodes=2)
    pva.check_demos(synthetic_dataset_no_state, ["act"], preset, episodes=2)
    pva.check_demos(synthetic_dataset_no_state, ["psg"], {"train": ["--policy.env_state=none"]}, episodes=2)
    # A preset whose head reads a camera the demos lack is refused with the recording that has it.
    wrist = {"env": "aloha_transfer_cube", "record": {"cameras": ["top", "right_wrist"]},
             "train": ["--policy.env_state=none"]}
    with pytest.raises(SystemExit, match=r"camera\(s\) \['right_wrist'\], which .* does not have: record the demos "
                                         r"with them \(lerobot-psg-record --env=aloha_transfer_cube "
                                         r"--cameras=top,right_wrist"):
        pva.check_demos(synthetic_dataset_no_state, ["psg"], wrist, episodes=2)
    # The deprecated spellings are still understood, folded as the config folds them.
    with pytest.raises(SystemExit, match=r"\(--policy.env_state=input\): a privileged input"):
        pva.check_demos(demos, ["psg"], {"train": ["--policy.use_env_state=true"]}, episodes=3)
    with pytest.raises(SystemExit, match=r"--policy.env_state=estimate\+visual learns .* has none"):
        pva.check_demos(synthetic_dataset_no_state, ["psg"], {"train": ["--policy.estimate_env_state=true"]},
                        episodes=2)
    assert pva.reads_object_labels({"pretrain": [], "train": ["--policy.estimate_env_state=true",
                                                              "--policy.head_reads_visual=false"]})
    assert pva.reads_object_labels({"pretrain": [f"--policy.state_keys=[observation.state,{ENV_STATE}]"],
                                    "train": []})
    assert not pva.reads_object_labels({"pretrain": ["--policy.state_keys=[observation.state]"],
                                        "train": ["--policy.env_state=none"]})

    flags = ["--steps=10", f"--policy.state_keys=[observation.state,{ENV_STATE}]"]
    assert pva.without_privileged_state(flags, pva.dataset_features(demos)) == flags
    assert pva.without_privileged_state(flags, pva.dataset_features(synthetic_dataset_no_state)) == \
        ["--steps=10", "--policy.state_keys=[observation.state]"]


def test_report_says_act_trains_on_the_copy(tmp_path, monkeypatch):
    written = {}
    monkeypatch.setattr(pva, "REPO", tmp_path)
    monkeypatch.setattr(pva, "write_section", lambda name, heading, body: written.update(body=body))
    (tmp_path / "docs").mkdir()
    common = dict(seed=0, success_rate=0.5, avg_max_reward=2.0, train_seconds=60, eval_seconds=30, params=10**6,
                  trainable_params=10**6, episodes=3, eval_episodes=2)
    runs = {"psg": dict(budget_min=None, machine={"cpus": 2, "load_average_1min": 0.1}, commit="abc", date="d"),
            "act": dict(budget_min=1.0, act_root="/machine/long/gone/act_demos", env_state_removed=True, act_steps=500)}
    for method, extra in runs.items():
        (tmp_path / "runs" / f"{method}_s0").mkdir(parents=True)
        (tmp_path / "runs" / f"{method}_s0" / "result.json").write_text(json.dumps(dict(method=method, **common,
                                                                                        **extra)))
    args = type("A", (), {"out": tmp_path / "runs", "preset": pva.PRESET, "records": None})()
    pva.report(args)
    # named by its place under the output folder, not by the absolute path of the machine that ran it
    assert "ACT trains on a copy of them without it (`<out>/act_demos`)" in written["body"]
    assert "/machine/long/gone" not in written["body"]
    assert "ACT reached 500 steps" in written["body"]
    assert 'Machine: `{"cpus": 2}`.' in written["body"]  # without the load, which is not the machine
    assert "predate recording their machine: act_s0" in written["body"] and "d (abc)" in written["body"]
    runs["act"].update(env_state_removed=False)
    (tmp_path / "runs" / "act_s0" / "result.json").write_text(json.dumps(dict(method="act", **common, **runs["act"])))
    pva.report(args)
    assert "The demos have no observation.environment_state" in written["body"]
    assert "other work on the machine" not in written["body"]

    # A run with another readout is a row of its own, after the preset's rows; one timed beside other work says so.
    (tmp_path / "runs" / "psg_cls_s0").mkdir()
    (tmp_path / "runs" / "psg_cls_s0" / "result.json").write_text(json.dumps(dict(
        method="psg", readout="cls", **{**common, "success_rate": 0.25}, busy_cores_at_start=1.0,
        busy_cores_at_end=0.0)))
    pva.report(args)
    table = [line for line in written["body"].splitlines() if line.startswith("| psg_jepa")]
    assert table[0].startswith("| psg_jepa, psg encoder | 1 | 0.50")
    assert table[1].startswith("| psg_jepa, psg encoder, head's visual input: `cls` only (no thumbnail) | 1 | 0.25")
    assert "other work on the machine at their start or end" in written["body"]
    assert "psg_cls_s0 (1.0 cores busy)" in written["body"]

    # Before any ACT run has finished the report does not guess what ACT trained on or its budget.
    (tmp_path / "runs" / "act_s0" / "result.json").unlink()
    pva.report(args)
    assert "No ACT run has finished yet." in written["body"] and "environment_state" not in written["body"]
    assert "no ACT run yet, so no training budget for ACT" in written["body"] and "a None" not in written["body"]


def test_a_label_free_setting_run_with_another_readout_is_a_row_of_its_own(tmp_path, monkeypatch):
    """`--preset <a label-free setting> --readout cls_pixels` records the preset's setting name: its runs must not
    be pooled into that setting's row (nor its psg vs lewm verdict)."""
    written = {}
    monkeypatch.setattr(pva, "REPO", tmp_path)
    monkeypatch.setattr(pva, "write_section", lambda name, heading, body: written.update({name: body}))
    (tmp_path / "docs").mkdir()
    common = dict(train_seconds=60, eval_seconds=30, episodes=3, eval_episodes=2, avg_max_reward=1.0,
                  max_rewards=[0.0, 4.0], machine={"cpus": 2}, commit="abc", date="d", setting="frozen_te",
                  preset="configs/policy/x.json")
    for method, seed, readout, success in [("psg", 0, None, 0.5), ("lewm", 0, None, 0.5),
                                           ("psg", 0, "cls_pixels", 1.0), ("lewm", 0, "cls_pixels", 0.0)]:
        run = pva.run_name(method, seed, readout, "frozen_te")
        (tmp_path / "runs" / run).mkdir(parents=True)
        (tmp_path / "runs" / run / "result.json").write_text(json.dumps(dict(
            method=method, seed=seed, readout=readout or "cls", success_rate=success, **common)))
    (tmp_path / "records").mkdir()
    pva.report(type("A", (), {"out": tmp_path / "runs", "preset": pva.PRESET, "records": tmp_path / "records"})())
    body = written["policy_label_free"]
    rows = [line.split(" | ")[:5] for line in body.splitlines() if line.startswith("| `")]
    assert rows == [["| `frozen_te`", "psg", "no", "0", "0.50 ± 0.00"], ["| `frozen_te`", "lewm", "no", "0", "0.50 ± 0.00"],
                    ["| `frozen_te, cls_pixels`", "psg", "no", "0", "1.00 ± 0.00"],
                    ["| `frozen_te, cls_pixels`", "lewm", "no", "0", "0.00 ± 0.00"]]
    assert "`frozen_te`, psg vs lewm: psg 1/2 vs 1/2" in body
    assert "`frozen_te, cls_pixels`, psg vs lewm: psg 2/2 vs 0/2" in body
    resumed = tmp_path / "runs" / pva.run_name("psg", 0, None, "frozen_te") / "result.json"
    resumed.write_text(json.dumps({**json.loads(resumed.read_text()), "resumed_from": {"train": 2000}}))
    pva.report(type("A", (), {"out": tmp_path / "runs", "preset": pva.PRESET, "records": tmp_path / "records"})())
    assert "psg_frozen_te_s0 (train resumed from step 2000: its last part's time only)" in written["policy_label_free"]


def test_the_label_free_plot_names_every_encoder_even_one_absent_from_the_first_setting(tmp_path, monkeypatch):
    """The legend used to name only the encoders of the first setting drawn: random init, run only in a later one,
    was an unnamed red bar."""
    import matplotlib.figure

    legends = []
    monkeypatch.setattr(pva, "REPO", tmp_path)
    monkeypatch.setattr(pva, "write_section", lambda name, heading, body: None)
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda fig, *a, **k: legends.append(
        [t.get_text() for ax in fig.axes for t in ax.get_legend().get_texts()]))
    (tmp_path / "docs").mkdir()
    common = dict(train_seconds=60, eval_seconds=30, episodes=3, eval_episodes=2, avg_max_reward=1.0,
                  max_rewards=[0.0, 4.0], machine={"cpus": 2}, commit="abc", date="d", readout="cls",
                  preset="configs/policy/x.json")
    for method, setting in [("psg", "paper"), ("lewm", "paper"), ("psg", "frozen_te"), ("random", "frozen_te")]:
        run = pva.run_name(method, 0, None, setting)
        (tmp_path / "runs" / run).mkdir(parents=True)
        (tmp_path / "runs" / run / "result.json").write_text(json.dumps(dict(
            method=method, seed=0, setting=setting, success_rate=0.5, **common)))
    (tmp_path / "records").mkdir()
    pva.report(type("A", (), {"out": tmp_path / "runs", "preset": pva.PRESET, "records": tmp_path / "records"})())
    assert legends[-1] == [pva.ENCODER_NAMES[m] for m in ("psg", "lewm", "random")]


def test_a_readout_run_reuses_the_encoder_of_the_preset_run(tmp_path, monkeypatch):
    preset = json.loads(pva.PRESET.read_text())
    assert pva.encode_section(preset, None) == preset["encode"]
    assert pva.encode_section(preset, "cls") == {"visual_readout": "cls"}
    assert pva.run_name("psg", 1, None) == "psg_s1" and pva.run_name("psg", 1, "cls") == "psg_cls_s1"
    assert pva.run_name("act", 1, "cls") == "act_s1"  # ACT has no readout: the same run

    base = tmp_path / "psg_s0"
    base.mkdir()
    (base / "result.json").write_text(json.dumps({"seconds": {"pretrain": 600.0, "encode": 1, "train": 2}}))
    commands = []

    def fake_run(cmd, log, timeout=None):
        commands.append([str(c) for c in cmd])
        return 5.0

    a = type("A", (), {"episodes": 3, "root": tmp_path / "demos", "out": tmp_path, "readout": "cls", "records": None, "setting": None})()
    monkeypatch.setattr(runner, "run_logged", fake_run)  # the head's stages run through benchmarks/runner.py
    encoder = str(base / "world_model" / "checkpoints" / "last" / "pretrained_model")
    Path(encoder).mkdir(parents=True)
    res = pva.run_psg_jepa(a, "psg", 0, tmp_path / "psg_cls_s0", preset)
    assert [Path(c[0]).name for c in commands] == ["lerobot-psg-encode", "lerobot-train"]  # no pretraining
    assert f"--encoder={encoder}" in commands[0] and "--visual_readout=cls" in commands[0]
    assert not any(c.startswith("--thumbnail_size") for c in commands[0])
    assert "--policy.readout.type=cls" in commands[1] and f"--policy.encoder_path={encoder}" in commands[1]
    assert res["seconds"] == {"pretrain": 600.0, "encode": 5.0, "train": 5.0} and res["readout"] == "cls"


def test_act_budget_comes_from_an_idle_psg_run_never_from_one_timed_beside_other_work(tmp_path):
    from types import SimpleNamespace

    def psg_run(seed, seconds, busy_start, busy_end=0.0):
        d = tmp_path / f"psg_s{seed}"
        d.mkdir()
        (d / "result.json").write_text(json.dumps({"train_seconds": seconds, "busy_cores_at_start": busy_start,
                                                   "busy_cores_at_end": busy_end}))

    a = SimpleNamespace(setting=None, out=tmp_path, budget_min=None, records=None)
    assert pva.act_budget_s(a, 0) == (45.0 * 60, "the 45-minute default (no psg run of this seed)")
    psg_run(1, 2400.0, busy_start=1.0)  # beside a job that kept a core busy
    with pytest.raises(SystemExit, match="--budget_min"):
        pva.act_budget_s(a, 1)
    psg_run(0, 2000.0, busy_start=None)  # predates the busy record: counted as idle, as the report does
    psg_run(2, 2200.0, busy_start=0.1, busy_end=0.9)  # busy at its end
    assert pva.act_budget_s(a, 0) == (2000.0, "psg_s0's pipeline")
    assert pva.act_budget_s(a, 1) == (2000.0, "the mean pipeline of psg_s0 (timed idle)")
    assert pva.act_budget_s(SimpleNamespace(setting=None, out=tmp_path, budget_min=30.0, records=None), 1) == (1800.0, "--budget_min")


def test_a_sitting_starts_a_run_only_if_the_longest_finished_run_of_its_method_fits(tmp_path, capsys):
    import time
    from types import SimpleNamespace

    for name, seconds in {"psg_s0": 2000.0, "psg_s1": 2600.0, "psg_cls_s0": 500.0}.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "result.json").write_text(json.dumps({"train_seconds": seconds, "eval_seconds": 300.0}))
    a = SimpleNamespace(setting=None, out=tmp_path, readout=None, records=None)
    now = time.time()

    def until(seconds):  # a sitting that ends `seconds` from now
        return Sitting.until(now + seconds, "[policy_vs_act] ")

    # lewm has no run yet: the longest psg_jepa run stands in for it (the same pipeline); ACT has only its own.
    assert pva.expected_run_s(a, "psg") == 2900.0 and pva.expected_run_s(a, "lewm") == 2900.0
    assert pva.expected_run_s(a, "act") is None
    assert pva.fits_in_sitting(a, "psg", 2, Sitting(None))  # no --hours: everything runs
    assert pva.fits_in_sitting(a, "psg", 2, until(3000))
    assert not pva.fits_in_sitting(a, "psg", 2, until(2800))
    assert "[policy_vs_act] psg_s2: expected 48 min, 47 min left in this sitting: left for the next (the same " \
           "command goes on from it)" in capsys.readouterr().out
    assert pva.fits_in_sitting(a, "psg", 1, until(-10))  # finished: returned from its result, whatever the time
    assert pva.fits_in_sitting(a, "lewm", 0, until(3000)) and not pva.fits_in_sitting(a, "lewm", 0, until(60))
    assert pva.fits_in_sitting(a, "act", 0, until(60)) and not pva.fits_in_sitting(a, "act", 0, until(-1))
    cls = SimpleNamespace(setting=None, out=tmp_path, readout="cls", records=None)  # the readout runs are timed on their own
    assert pva.expected_run_s(cls, "psg") == 800.0 and pva.fits_in_sitting(cls, "psg", 1, until(900))


def test_a_run_another_invocation_is_running_is_skipped_and_every_turn_is_logged(tmp_path, monkeypatch):
    """The invocation and stage logs beside the records, as the study's: ran, skipped (finished), deferred (does not
    fit the sitting), busy (another invocation on the same --out holds its lock); the report's glob of the records
    reads neither log."""
    from types import SimpleNamespace

    records, out = tmp_path / "records", tmp_path / "out"
    a = SimpleNamespace(setting=None, out=out, records=records, readout=None, budget_min=None)
    result = {"method": "psg", "seed": 0, "train_seconds": 2000.0, "eval_seconds": 300.0}

    def fake_run(a, method, seed, preset):  # as one_run finishes: result.json under --out and the record
        res = {**result, "method": method, "seed": seed}
        pva.run_results(a).write(pva.run_name(method, seed, None), res)
        pva.run_records(a).write(pva.run_name(method, seed, None), res)
        return res

    monkeypatch.setattr(pva, "one_run", fake_run)
    log = StageLog(records, new_invocation(preset="p", setting=None))
    pva.run_in_turn(a, "psg", 0, {}, Sitting(None), log)
    pva.run_in_turn(a, "psg", 0, {}, Sitting(None), log)  # finished now
    with unit_lock(out / "locks", "psg_s1") as ours:  # as the other invocation's run_in_turn holds it
        assert ours
        pva.run_in_turn(a, "psg", 1, {}, Sitting(None), log)
    pva.run_in_turn(a, "psg", 2, {}, Sitting.until(time.time() + 60), log)  # 38 min expected
    assert [(e["stage"], e["status"]) for e in read_stage_log(records)] == [
        ("psg_s0", "ran"), ("psg_s0", "skipped"), ("psg_s1", "busy"), ("psg_s2", "deferred")]
    assert not (out / "psg_s1").exists() and not (out / "psg_s2").exists()
    assert [i["preset"] for i in read_invocations(records)] == ["p"]
    # The records as the driver wrote them before the runner: `<records>/<run>.json` (indent 2, a newline at the
    # end) and `<out>/<run>/result.json` (no newline); the logs beside them are no runs.
    assert (records / "psg_s0.json").read_text() == json.dumps(result, indent=2) + "\n"
    assert (out / "psg_s0" / "result.json").read_text() == json.dumps(result, indent=2)
    assert {p.name for p in records.iterdir()} == {"psg_s0.json", "invocations.jsonl", "stage_log.jsonl"}
    assert [r["run"] for r in pva.finished_runs(a)] == ["psg_s0"]
    shutil.rmtree(out)
    assert [r["run"] for r in pva.finished_runs(a)] == ["psg_s0"]  # the record alone
    pva.run_in_turn(a, "psg", 1, {}, Sitting(None), log)  # the lock is free again
    assert read_stage_log(records)[-1]["stage"] == "psg_s1" and read_stage_log(records)[-1]["status"] == "ran"


def test_a_run_kept_only_in_the_records_is_finished_and_its_gone_encoder_is_pretrained_again(tmp_path, monkeypatch):
    """A new machine: --out is empty, benchmarks/records/policy_vs_act still has the finished runs (committed)."""
    from types import SimpleNamespace

    records, out = tmp_path / "records", tmp_path / "out"
    records.mkdir()
    out.mkdir()
    result = {"method": "psg", "seed": 0, "train_seconds": 2100.0, "eval_seconds": 300.0,
              "seconds": {"pretrain": 1200.0, "encode": 60.0, "train": 840.0},
              "encoder": str(out / "psg_s0" / "world_model" / "checkpoints" / "last" / "pretrained_model")}
    (records / "psg_s0.json").write_text(json.dumps(result))
    a = SimpleNamespace(setting=None, out=out, records=records, readout=None, budget_min=None)
    assert [r["run"] for r in pva.finished_runs(a)] == ["psg_s0"]
    assert pva.one_run(a, "psg", 0, {})["train_seconds"] == 2100.0  # not run again
    assert pva.act_budget_s(a, 0) == (2100.0, "psg_s0's pipeline")
    # An output of this machine wins over the record of the same run.
    (out / "psg_s0").mkdir()
    (out / "psg_s0" / "result.json").write_text(json.dumps({**result, "train_seconds": 2000.0}))
    assert [r["train_seconds"] for r in pva.finished_runs(a)] == [2000.0]

    # The cls run would reuse psg_s0's encoder, which is gone with the old machine: it pretrains its own.
    commands = []
    for module in (pva, runner):  # the head's commands, and the encoder's pretraining (benchmarks/runner.py)
        monkeypatch.setattr(module, "run_logged", lambda cmd, log, timeout=None: commands.append(cmd) or 5.0)
    monkeypatch.setattr(pva, "dataset_features", lambda root: {})
    cls = SimpleNamespace(setting=None, out=out, records=records, readout="cls", episodes=3, root=tmp_path / "demos",
                          pretrain_root=tmp_path / "demos")
    pva.run_psg_jepa(cls, "psg", 0, out / "psg_cls_s0", json.loads(pva.PRESET.read_text()))
    assert [Path(str(c[0])).name for c in commands] == ["lerobot-train", "lerobot-psg-encode", "lerobot-train"]

    # --pretrain_root: the encoder pretrains on that recording, the head encodes and trains on --root's.
    commands.clear()
    two = SimpleNamespace(**{**vars(cls), "root": tmp_path / "demos_two_cameras", "readout": None, "setting": "x"})
    pva.run_psg_jepa(two, "psg", 1, out / "psg_x_s1", json.loads(pva.PRESET.read_text()))
    roots = [[c for c in map(str, cmd) if c.startswith("--dataset.root=")] for cmd in commands]
    assert roots == [[f"--dataset.root={tmp_path / 'demos'}"], [f"--dataset.root={tmp_path / 'demos_two_cameras'}"],
                     [f"--dataset.root={out / 'psg_x_s1' / 'data_encoded'}"]]


def test_a_stopped_benchmark_stops_the_run_it_started_in_its_own_session(tmp_path):
    """run_logged starts each CLI in a session of its own (the budget's SIGINT must reach its whole group), so a
    Ctrl-C on the terminal does not reach it: on Ctrl-C or SIGTERM the benchmark stops the run's group itself
    instead of leaving it training on."""
    import os
    import signal
    import threading
    import time

    from lerobot_psg.stage_runner import stopped_by_sigterm

    pid_file, stopped_by = tmp_path / "child.pid", tmp_path / "stopped_by"
    # The pid is written inside the try: the SIGINT may come as soon as the pid is readable, and one that landed
    # between the write and the try would end the child before its handler (a CI run once lost that race).
    child = (f"import os, time\ntry:\n    open({str(pid_file)!r}, 'w').write(str(os.getpid()))\n    time.sleep(120)\n"
             f"except KeyboardInterrupt:\n    open({str(stopped_by)!r}, 'w').write('SIGINT')\n")

    def sigterm_once_started():
        while not pid_file.is_file() or not pid_file.read_text():
            time.sleep(0.05)
        # To the main thread, as `kill` reaches a single-threaded driver: a process-directed signal may land on
        # another of pytest's threads, whose handler run does not interrupt the main thread's waitpid, so the
        # benchmark saw it only when the child ended on its own (CI lost that race once).
        signal.pthread_kill(threading.main_thread().ident, signal.SIGTERM)

    before = signal.getsignal(signal.SIGTERM)
    ignored = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as in a driver started by `nohup ... &`
    try:
        threading.Thread(target=sigterm_once_started, daemon=True).start()
        with pytest.raises(KeyboardInterrupt), stopped_by_sigterm():
            pva.run_logged([sys.executable, "-c", child], tmp_path / "run.log")
    finally:
        signal.signal(signal.SIGINT, ignored)
    # It stopped as Ctrl-C stops it (its KeyboardInterrupt ran), not by the SIGKILL after the grace.
    assert stopped_by.read_text() == "SIGINT"
    pid = int(pid_file.read_text())
    with pytest.raises(ProcessLookupError):
        os.killpg(pid, 0)  # its session's group is gone (it was reaped: no zombie left either)
    assert signal.getsignal(signal.SIGTERM) is before  # the handler is ours only while the benchmark runs


def test_a_stopped_psg_jepa_run_keeps_its_encoding_and_resumes_its_head(tmp_path, monkeypatch):
    """A session's end stops a run in its head's training, after a checkpoint: the next invocation does not encode
    the demos again and resumes the head from that checkpoint (LeRobot's --resume); the record says from where."""
    from types import SimpleNamespace

    from test_runner import checkpointed

    preset = json.loads(pva.PRESET.read_text())
    encoder = tmp_path / "encoders" / "psg_s0" / "pretrained_model"
    encoder.mkdir(parents=True)
    (encoder / "model.safetensors").write_bytes(b"w")
    monkeypatch.setattr(pva, "pretrained_encoder", lambda *args: (encoder, 60.0))
    monkeypatch.setattr(pva, "dataset_features", lambda root: {})
    run_dir = tmp_path / "psg_s0"
    commands = []

    def stopped_in_training(cmd, log, timeout=None):
        commands.append([str(c) for c in cmd])
        if Path(cmd[0]).name == "lerobot-train":
            checkpointed(run_dir / "policy", 2000)
            raise KeyboardInterrupt("signal 15")
        return 5.0

    a = SimpleNamespace(episodes=3, root=tmp_path / "demos", pretrain_root=tmp_path / "demos", out=tmp_path,
                        readout=None, records=None, setting=None)
    monkeypatch.setattr(runner, "run_logged", stopped_in_training)
    with pytest.raises(KeyboardInterrupt):
        pva.run_psg_jepa(a, "psg", 0, run_dir, preset)
    assert [Path(c[0]).name for c in commands] == ["lerobot-psg-encode", "lerobot-train"]

    commands.clear()
    monkeypatch.setattr(runner, "run_logged", lambda cmd, log, timeout=None: commands.append(
        [str(c) for c in cmd]) or 9.0)
    res = pva.run_psg_jepa(a, "psg", 0, run_dir, preset)
    config = run_dir / "policy" / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    assert commands == [[str(runner.BIN / "lerobot-train"), f"--config_path={config}", "--resume=true"]]
    assert res["seconds"] == {"pretrain": 60.0, "encode": 5.0, "train": 9.0} and res["resumed_from"] == {"train": 2000}


def test_a_setting_of_the_same_encoder_and_readout_trains_on_the_encoding_another_setting_made(tmp_path, monkeypatch):
    """An encoding is the same whatever head reads it: a second setting's run (another head recipe) encodes nothing
    and trains on the first's; a run of another readout, or of another encoder, encodes its own."""
    from types import SimpleNamespace

    preset = json.loads(pva.PRESET.read_text())
    encoders = {}
    for seed in (0, 1):
        encoders[seed] = tmp_path / "encoders" / f"psg_s{seed}" / "pretrained_model"
        encoders[seed].mkdir(parents=True)
        (encoders[seed] / "model.safetensors").write_bytes(b"w%d" % seed)
    monkeypatch.setattr(pva, "pretrained_encoder", lambda out, method, seed, *args: (encoders[seed], 60.0))
    monkeypatch.setattr(pva, "dataset_features", lambda root: {})
    commands = []

    def fake_run(cmd, log, timeout=None):
        cmd = [str(c) for c in cmd]
        commands.append(cmd)
        root = next((c.removeprefix("--output_root=") for c in cmd if c.startswith("--output_root=")), None)
        if root:
            Path(root).mkdir(parents=True)
        return 7.0

    monkeypatch.setattr(runner, "run_logged", fake_run)

    def run(setting, seed=0, readout=None):
        commands.clear()
        a = SimpleNamespace(episodes=3, root=tmp_path / "demos", pretrain_root=tmp_path / "demos", out=tmp_path,
                            readout=readout, records=None, setting=setting)
        res = pva.run_psg_jepa(a, "psg", seed, tmp_path / pva.run_name("psg", seed, readout, setting), preset)
        return res, [Path(c[0]).name for c in commands]

    first, ran = run("a")
    assert ran == ["lerobot-psg-encode", "lerobot-train"]
    second, ran = run("b")
    assert ran == ["lerobot-train"] and second["seconds"]["encode"] == 7.0  # the encoding's own seconds
    assert f"--dataset.root={tmp_path / 'psg_a_s0' / 'data_encoded'}" in commands[0]
    assert not (tmp_path / "psg_b_s0" / "encode.done.json").exists()
    _, ran = run("b", readout="cls")  # another readout: another encoding
    assert ran == ["lerobot-psg-encode", "lerobot-train"]
    _, ran = run("a", seed=1)  # another encoder
    assert ran == ["lerobot-psg-encode", "lerobot-train"]
    # The first run, run again, keeps its own encoding (a run that encoded itself never reads another's).
    _, ran = run("a")
    assert ran == ["lerobot-train"] and f"--dataset.root={tmp_path / 'psg_a_s0' / 'data_encoded'}" in commands[0]
    # Compared as lerobot-psg-encode parses them: a flag spelled out at its default is the same encoding.
    marker = tmp_path / "psg_a_s0" / "encode.done.json"
    done = json.loads(marker.read_text())
    assert not any(c.startswith("--batch_size") for c in done["cmd"])
    marker.write_text(json.dumps({**done, "cmd": [*done["cmd"], "--batch_size=128", "--device=cpu"]}))
    _, ran = run("c")
    assert ran == ["lerobot-train"]
    marker.write_text(json.dumps({**done, "cmd": [*done["cmd"], "--device=cuda"]}))
    _, ran = run("d")
    assert ran == ["lerobot-psg-encode", "lerobot-train"]
