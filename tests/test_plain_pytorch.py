import subprocess
import sys
from pathlib import Path

WORLD_MODEL = Path(__file__).parents[1] / "lerobot_psg" / "world_model"


def test_world_model_sources_do_not_import_lerobot():
    for path in WORLD_MODEL.glob("*.py"):
        text = path.read_text()
        assert "import lerobot" not in text and "from lerobot." not in text.replace("from lerobot_psg", ""), path


def test_the_package_reaches_into_neither_examples_nor_benchmarks():
    """examples/ and benchmarks/ import the package (lerobot_psg/recipe.py, stage_runner.py), never the other way;
    the world model imports neither of those drivers' helpers."""
    package = WORLD_MODEL.parent
    for path in package.rglob("*.py"):
        text = path.read_text()
        assert "sys.path" not in text and "aloha_transfer_cube import" not in text, path
        assert "results_section" not in text and "import study" not in text, path
    for path in WORLD_MODEL.rglob("*.py"):
        text = path.read_text()
        assert "lerobot_psg.recipe" not in text and "lerobot_psg.stage_runner" not in text, path


def test_world_model_runs_where_lerobot_cannot_be_imported():
    code = (
        "import sys; sys.modules['lerobot'] = None\n"  # any `import lerobot` now raises ImportError
        "import torch\n"
        "from lerobot_psg.world_model import SIZE_PRESETS, WorldModel, WorldModelConfig, load_variant\n"
        "cfg = WorldModelConfig(**SIZE_PRESETS['tiny'], action_dim=2, frameskip=2, state_dim=2, joint_dim=2,"
        " sigreg_num_proj=8, objective=load_variant('psg'))\n"
        "loss, terms = WorldModel(cfg).loss(torch.rand(2, 4, 3, 32, 32), torch.randn(2, 3, 4),"
        " torch.randn(2, 4, 2), torch.randn(2, 4, 2))\n"
        "assert torch.isfinite(loss)\n"
        "assert not any(m.startswith('lerobot.') for m in sys.modules)\n"
        "print('ok')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]


def test_plugin_is_discovered_by_its_distribution_name():
    from importlib.metadata import distribution

    assert distribution("lerobot_policy_psg_jepa").metadata["Name"] == "lerobot_policy_psg_jepa"
    code = ("from lerobot.utils.import_utils import register_third_party_plugins\n"
            "register_third_party_plugins()\n"
            "from lerobot.configs.policies import PreTrainedConfig\n"
            "print(sorted(k for k in PreTrainedConfig.get_known_choices() if k.startswith('psg')))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "'psg_world_model'" in res.stdout, res.stderr[-2000:]
