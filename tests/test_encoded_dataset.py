"""lerobot-psg-encode writes a frozen encoder's outputs as a LeRobotDataset; psg_jepa trains on it through the real
lerobot-train, sees exactly what it would compute from the images, and the checkpoint is an ordinary image policy."""

import json
import subprocess

import pytest
import torch
from conftest import cli
from torch.utils.data import default_collate

REPO_ID = "local/synthetic_arm"


@pytest.fixture(scope="module")
def encoder_ckpt(tmp_path_factory, synthetic_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from lerobot_psg.pretrain.configuration_psg_world_model import PSGWorldModelConfig

    cfg = PSGWorldModelConfig(model_size="tiny", frameskip=3, sigreg_num_proj=16, device="cpu")
    wm = make_policy(cfg, ds_meta=LeRobotDatasetMetadata(REPO_ID, root=synthetic_dataset))
    bn = wm.model.encoder.projector.net[1]
    bn.running_mean.uniform_(-1, 1)  # not the fresh statistics: a loaded encoder cannot pass for a new one
    out = tmp_path_factory.mktemp("wm") / "pretrained_model"
    wm.save_pretrained(out)
    return out


def encode(encoder, dataset, out, *extra):
    return subprocess.run([cli("lerobot-psg-encode"), f"--encoder={encoder}", f"--dataset.repo_id={REPO_ID}",
                           f"--dataset.root={dataset}", f"--output_root={out}", *extra],
                          capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize("readout", ["cls", "patches", "cls_pixels"])
def test_a_batch_of_the_encoded_dataset_is_the_image_batch(encoder_ckpt, synthetic_dataset, tmp_path, readout):
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from lerobot_psg.policy.configuration_psg_jepa import HeadSpec, PSGJEPAConfig, ReadoutSpec

    res = encode(encoder_ckpt, synthetic_dataset, tmp_path / "enc", f"--visual_readout={readout}", "--thumbnail_size=4")
    assert res.returncode == 0, res.stderr[-2000:]
    meta = json.loads((tmp_path / "enc" / "meta" / "psg_encoded.json").read_text())
    assert meta["visual_readout"] == readout and list(meta["cameras"]) == ["observation.images.top"]
    if readout == "cls_pixels":  # the latent, then 3 x 4 x 4 thumbnail values per frame
        assert meta["thumbnail_size"] == 4 and meta["output_shape"] == [meta["output_shape"][0]]

    def policy_on(root, preload=False):
        cfg = PSGJEPAConfig(encoder_path=str(encoder_ckpt), freeze_encoder=True,
                            readout=ReadoutSpec(type=readout, queries=2, value_dim=4, thumbnail_size=4),
                            chunk_size=4, n_action_steps=4, head=HeadSpec(hidden_dim=32), preload_encoded=preload,
                            device="cpu")
        ds_meta = LeRobotDatasetMetadata(REPO_ID, root=root)
        torch.manual_seed(0)
        policy = make_policy(cfg, ds_meta=ds_meta)
        pre, _ = make_pre_post_processors(policy.config, dataset_stats=ds_meta.stats)
        ds = LeRobotDataset(REPO_ID, root=root, delta_timestamps=resolve_delta_timestamps(policy.config, ds_meta))
        return policy, pre, ds

    image_policy, image_pre, image_ds = policy_on(synthetic_dataset)
    enc_policy, enc_pre, enc_ds = policy_on(tmp_path / "enc")
    # Trained on encoded data, the policy still declares the camera: lerobot-eval feeds it frames.
    assert enc_policy.config.input_features["observation.images.top"] == \
        image_policy.config.input_features["observation.images.top"]
    assert not any(k.startswith("observation.encoded") for k in enc_policy.config.input_features)
    idx = [0, 2, 39, 40, 75, 159]  # episode starts (earlier frame clamped), ends (padded chunks)
    image_batch = image_pre(default_collate([image_ds[i] for i in idx]))
    enc_batch = enc_pre(default_collate([enc_ds[i] for i in idx]))
    assert "observation.images.top" not in enc_batch
    # Preloaded: the dataset returns single rows (no delta-timestamp windows), the policy builds the windows.
    pre_policy, pre_pre, pre_ds = policy_on(tmp_path / "enc", preload=True)
    assert pre_ds.delta_timestamps is None
    pre_batch = pre_pre(default_collate([pre_ds[i] for i in idx]))
    assert pre_batch["action"].shape == (len(idx), 2)  # one row: the window is not the dataset's any more
    for p in (enc_policy, pre_policy):
        p.load_state_dict(image_policy.state_dict())
    for p in (image_policy, enc_policy, pre_policy):
        p.train()
    with torch.no_grad():
        loss_images, _ = image_policy.forward(image_batch)
        loss_encoded, _ = enc_policy.forward(enc_batch)
        loss_preloaded, _ = pre_policy.forward(pre_batch)
    assert torch.allclose(loss_images, loss_encoded, atol=1e-5)
    assert torch.allclose(loss_images, loss_preloaded, atol=1e-5)
    if readout == "cls_pixels":  # a policy that wants another thumbnail is told to re-encode
        from lerobot_psg.errors import PSGConfigError

        with pytest.raises(PSGConfigError, match="--thumbnail_size=2"):
            make_policy(PSGJEPAConfig(encoder_path=str(encoder_ckpt), freeze_encoder=True,
                                      readout=ReadoutSpec(type=readout, thumbnail_size=2), device="cpu"),
                        ds_meta=LeRobotDatasetMetadata(REPO_ID, root=tmp_path / "enc"))


def test_lerobot_train_on_an_encoded_dataset_writes_an_image_policy(encoder_ckpt, synthetic_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy

    assert encode(encoder_ckpt, synthetic_dataset, tmp_path / "enc", "--visual_readout=patches").returncode == 0
    args = [cli("lerobot-train"), "--policy.type=psg_jepa", f"--policy.encoder_path={encoder_ckpt}",
            "--policy.freeze_encoder=true", "--policy.head.hidden_dim=32", "--policy.chunk_size=4",
            "--policy.n_action_steps=4", f"--dataset.repo_id={REPO_ID}", f"--dataset.root={tmp_path / 'enc'}",
            "--steps=2", "--batch_size=4", "--num_workers=0", "--policy.device=cpu", "--wandb.enable=false",
            "--save_freq=2"]
    wrong = subprocess.run(args + [f"--output_dir={tmp_path / 'wrong'}"], capture_output=True, text=True, timeout=600)
    assert wrong.returncode != 0 and "--policy.readout.type=patches" in wrong.stderr  # encoded for patches
    res = subprocess.run(args + ["--policy.readout.type=patches", f"--output_dir={tmp_path / 'run'}"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    preloaded = subprocess.run(args + ["--policy.readout.type=patches", "--policy.preload_encoded=true",
                                       f"--output_dir={tmp_path / 'preloaded'}"],
                               capture_output=True, text=True, timeout=600)
    assert preloaded.returncode == 0, preloaded.stderr[-3000:]
    # Images alone: only the action is normalized at load (LeRobot's pipeline still needs an observation). Its
    # visual input z-scored: the statistics of the 2 steps x 4 samples travel with the checkpoint.
    images_only = subprocess.run(args + ["--policy.readout.type=patches", "--policy.preload_encoded=true",
                                         "--policy.use_proprio=false", "--policy.head.normalize_visual=true",
                                         f"--output_dir={tmp_path / 'images_only'}"],
                                 capture_output=True, text=True, timeout=600)
    assert images_only.returncode == 0, images_only.stderr[-3000:]
    for run in ("run", "preloaded", "images_only"):
        policy = PSGJEPAPolicy.from_pretrained(tmp_path / run / "checkpoints" / "last" / "pretrained_model")
        assert policy.config.cameras == ["observation.images.top"]
        frames = {"observation.images.top": torch.rand(1, 3, 24, 32), "observation.state": torch.zeros(1, 2)}
        assert policy.select_action(frames).shape == (1, 2)
        assert (policy.model.visual_norm is not None) == (run == "images_only")
    assert policy.model.visual_norm.count == 8 and policy.model.visual_norm.m2.sum() > 0
    assert LeRobotDatasetMetadata(REPO_ID, root=tmp_path / "enc").total_episodes == 4
    # On the image dataset there is nothing to preload: the error names the command that makes it.
    images = subprocess.run(args[:8] + [f"--dataset.root={synthetic_dataset}", *args[9:],
                                        "--policy.preload_encoded=true", f"--output_dir={tmp_path / 'img'}"],
                            capture_output=True, text=True, timeout=600)
    assert images.returncode != 0 and "lerobot-psg-encode" in images.stderr


def test_encode_refuses_an_existing_output_and_an_unknown_camera(encoder_ckpt, synthetic_dataset, tmp_path):
    (tmp_path / "exists").mkdir()
    res = encode(encoder_ckpt, synthetic_dataset, tmp_path / "exists")
    assert res.returncode == 2 and "--overwrite" in res.stderr
    res = encode(encoder_ckpt, synthetic_dataset, tmp_path / "x", "--cameras=wrist")
    assert res.returncode == 2 and "observation.images.top" in res.stderr


@pytest.mark.parametrize("cameras", [("top", "side"), ("image", "image2")], ids=["aloha_names", "libero_names"])
def test_a_head_on_two_encoded_cameras_reads_both_and_runs_on_their_frames(encoder_ckpt, tmp_path, cameras):
    """The wrist-camera lever: the encoder (pretrained on one camera) encodes both, and the head trained on the
    encoded dataset is an image policy of both cameras. With LeRobot's LIBERO camera names too, which LeRobot's
    statistics check would take for images in an encoded key (encoded_format.encoded_key)."""
    from lerobot_psg.evaluation.planar_arm_data import make_synthetic_dataset
    from lerobot_psg.policy.encoded_format import camera_key, encoded_key
    from lerobot_psg.policy.modeling_psg_jepa import PSGJEPAPolicy

    first, second = cameras
    make_synthetic_dataset(tmp_path / "two", num_episodes=3, length=20, camera=first, extra_cameras=(second,))
    res = encode(encoder_ckpt, tmp_path / "two", tmp_path / "enc", f"--cameras={first},{second}")
    assert res.returncode == 0, res.stderr[-3000:]
    keys = [k for k in json.loads((tmp_path / "enc" / "meta" / "info.json").read_text())["features"]
            if k.startswith("observation.encoded.")]
    assert all("image" not in k for k in keys) and [camera_key(k) for k in keys] == \
        [f"observation.images.{c}" for c in cameras] and [encoded_key(camera_key(k)) for k in keys] == keys
    run = subprocess.run([cli("lerobot-train"), "--policy.type=psg_jepa", f"--policy.encoder_path={encoder_ckpt}",
                          # the encoder was pretrained on "top"; the LIBERO-named dataset has no camera of that name
                          f"--policy.allow_encoder_camera_mismatch={str(first != 'top').lower()}",
                          "--policy.freeze_encoder=true", "--policy.preload_encoded=true",
                          "--policy.head.hidden_dim=32", "--policy.chunk_size=4", "--policy.n_action_steps=1",
                          "--policy.temporal_ensemble_coeff=0.01",
                          f"--dataset.repo_id={REPO_ID}", f"--dataset.root={tmp_path / 'enc'}", "--steps=2",
                          "--batch_size=4", "--num_workers=0", "--policy.device=cpu", "--wandb.enable=false",
                          "--save_freq=2", f"--output_dir={tmp_path / 'run'}"], capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    policy = PSGJEPAPolicy.from_pretrained(tmp_path / "run" / "checkpoints" / "last" / "pretrained_model")
    assert policy.config.cameras == [f"observation.images.{c}" for c in cameras]
    frames = {**{f"observation.images.{c}": torch.rand(1, 3, 24, 32) for c in cameras},
              "observation.state": torch.zeros(1, 2)}
    assert policy.select_action(frames).shape == (1, 2)


def test_the_head_input_scale_reads_the_latent_and_the_thumbnail_apart(encoder_ckpt, synthetic_dataset, tmp_path):
    """benchmarks/head_input_scale.py splits a cls_pixels encoding into its latent and thumbnail parts."""
    import sys
    from pathlib import Path

    import numpy as np

    from lerobot_psg.pretrain.statistics import read_columns

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    from head_input_scale import input_scale

    res = encode(encoder_ckpt, synthetic_dataset, tmp_path / "pix", "--visual_readout=cls_pixels", "--thumbnail_size=4")
    assert res.returncode == 0, res.stderr[-2000:]
    (row,) = input_scale(tmp_path / "pix")
    x = read_columns(tmp_path / "pix", ["observation.encoded.top", "index"])["observation.encoded.top"]
    assert len(row["thumbnail_std"]) == 3 * 4 * 4 and len(row["latent_std"]) == x.shape[1] - 48
    assert np.allclose(row["thumbnail_std"], x[:, -48:].std(0), atol=1e-5)
    assert 0 < row["latent_share"] < 1 and row["frames"] == len(x)
    z_var = np.minimum(x.std(0) / 0.01, 1) ** 2  # normalize_visual's floor: 0.01
    assert np.isclose(row["latent_share_z_scored"], z_var[:-48].sum() / z_var.sum(), rtol=1e-4)
    res = encode(encoder_ckpt, synthetic_dataset, tmp_path / "cls", "--visual_readout=cls")
    assert res.returncode == 0, res.stderr[-2000:]
    with pytest.raises(SystemExit, match="not a cls_pixels encoding"):
        input_scale(tmp_path / "cls")


def test_the_head_input_probe_scores_each_part_on_held_out_episodes_and_needs_the_object_label(
        encoder_ckpt, synthetic_dataset, tmp_path):
    """benchmarks/head_input_scale.py --probe: a ridge probe from the latent and from the thumbnail to the object's
    position (here the arm tip, which the frames show) and the robot state, scored on episodes it was not fit on;
    demos without observation.environment_state are refused with the recorder flag that adds it."""
    import sys
    from pathlib import Path

    import numpy as np

    from lerobot_psg.evaluation.planar_arm_data import make_synthetic_dataset

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    from head_input_scale import what_each_part_knows

    demos = tmp_path / "with_tip"
    make_synthetic_dataset(demos, num_episodes=6, length=40, env_state=True)
    res = encode(encoder_ckpt, demos, tmp_path / "pix", "--visual_readout=cls_pixels", "--thumbnail_size=4")
    assert res.returncode == 0, res.stderr[-2000:]
    rows = what_each_part_knows(tmp_path / "pix", frame_stride=2)
    assert [r["part"] for r in rows] == ["latent", "thumbnail"]
    for r in rows:
        assert r["frames"] == 6 * 40 // 2 and r["test_episodes"] == 1
        assert len(r["object position"]["mae_cm"]) == 2  # the tip's (x, y): at most the first 3 values
        assert all(np.isfinite(r[t]["r"]) for t in ("object position", "robot state"))
    # The thumbnail shows the arm, so it places the tip better than chance on an episode it never saw.
    assert rows[1]["object position"]["r"] > 0.3
    res = encode(encoder_ckpt, synthetic_dataset, tmp_path / "no_tip", "--visual_readout=cls_pixels",
                 "--thumbnail_size=4")
    assert res.returncode == 0, res.stderr[-2000:]
    with pytest.raises(SystemExit, match="--env_state"):
        what_each_part_knows(tmp_path / "no_tip")


def test_the_head_throughput_benchmark_times_each_worker_and_thread_count_with_the_datasets_readout(
        encoder_ckpt, synthetic_dataset, tmp_path):
    """benchmarks/head_throughput.py on a tiny cls_pixels encoding (a 4x4 thumbnail, which the policy refuses
    unless the benchmark passes the readout the dataset was encoded with): a row per worker and thread count, the
    first the baseline, and the JSON holds every run."""
    import sys
    from pathlib import Path

    res = encode(encoder_ckpt, synthetic_dataset, tmp_path / "pix", "--visual_readout=cls_pixels", "--thumbnail_size=4")
    assert res.returncode == 0, res.stderr[-2000:]
    preset = tmp_path / "preset.json"
    preset.write_text(json.dumps({"train": ["--policy.freeze_encoder=true", "--policy.preload_encoded=true",
                                            "--policy.head.hidden_dim=32", "--policy.chunk_size=4",
                                            "--policy.n_action_steps=4", "--batch_size=4", "--num_workers=0",
                                            "--steps=10000", "--log_freq=500", "--save_freq=2000"]}))
    script = Path(__file__).resolve().parent.parent / "benchmarks" / "head_throughput.py"
    out = subprocess.run([sys.executable, str(script), f"--encoded={tmp_path / 'pix'}", f"--encoder={encoder_ckpt}",
                          f"--preset={preset}", "--workers=0,1", "--threads=1,2", "--rounds=1", "--steps=20",
                          "--warmup=5", "--log_freq=5", f"--json={tmp_path / 'out.json'}"], capture_output=True,
                         text=True, timeout=900)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    rows = [line for line in out.stdout.splitlines() if line.startswith(("| 0 |", "| 1 |"))]
    assert [row.split(" | ")[:2] for row in rows] == [["| 0", "1"], ["| 0", "2"], ["| 1", "1"], ["| 1", "2"]]
    assert "| 1.00x |" in rows[0]
    result = json.loads((tmp_path / "out.json").read_text())
    assert [(r["workers"], r["threads"]) for r in result["runs"]] == [(0, 1), (0, 2), (1, 1), (1, 2)]
    assert all(r["steps_timed"] == 15 and r["step_s"] > 0 for r in result["runs"])
    # A worker changes where a batch is fetched, not which: the logged losses are the same.
    one_thread = [r["losses"] for r in result["runs"] if r["threads"] == 1]
    assert len(one_thread[0]) == 4 and one_thread[0] == one_thread[1]
    assert "threads=1: logged losses the same in every run" in out.stdout
