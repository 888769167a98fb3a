import ast
import re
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


def module_imports(package: Path) -> dict[str, set[str]]:
    """Each module of `package` (dotted name) and the package's modules it imports. `from pkg import sub` counts as
    an import of `pkg.sub` where that is a module, not of `pkg`'s __init__ (which every submodule runs anyway)."""
    modules = {}
    for path in package.rglob("*.py"):
        name = ".".join(path.relative_to(package.parent).with_suffix("").parts).removesuffix(".__init__")
        modules[name] = path
    graph = {}
    for name, path in modules.items():
        here = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = here.split(".")[: len(here.split(".")) - node.level + 1]
                    base = ".".join(parts + ([node.module] if node.module else []))
                subs = {f"{base}.{alias.name}" for alias in node.names} & modules.keys()
                edges |= subs or {base}
            elif isinstance(node, ast.Import):
                edges |= {alias.name for alias in node.names}
        graph[name] = {m for m in edges & modules.keys() if m != name and not name.startswith(m + ".")}
    return graph


def test_the_package_has_no_import_cycle():
    graph = module_imports(WORLD_MODEL.parent)
    assert len(graph) > 50  # the walk found the package
    done, path = set(), []

    def visit(module):
        if module in path:
            raise AssertionError("import cycle: " + " -> ".join(path[path.index(module):] + [module]))
        if module not in done:
            path.append(module)
            for imported in sorted(graph[module]):
                visit(imported)
            path.pop()
            done.add(module)

    for module in sorted(graph):
        visit(module)


def test_the_cycle_check_sees_a_cycle(tmp_path):
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from pkg import b\n")
    (package / "b.py").write_text("from .a import thing\n")
    assert module_imports(package) == {"pkg": set(), "pkg.a": {"pkg.b"}, "pkg.b": {"pkg.a"}}


def test_no_benchmark_reaches_into_examples_or_private_members():
    """What the benchmarks need from the example or from the policy is public API of the package. One exemption:
    pipeline_throughput times the pieces of LeRobot's own DatasetReader (`reader`), which are private to LeRobot."""
    for path in (WORLD_MODEL.parents[1] / "benchmarks").glob("*.py"):
        text = path.read_text()
        assert "sys.path" not in text and "from examples" not in text and "import examples" not in text, path
        assert not re.search(r"import[^\n]*\b_[a-z]", text), f"{path.name} imports a private name"
        exempt = {"self", "cls"} | ({"reader"} if path.name == "pipeline_throughput.py" else set())
        private = [m for m in re.findall(r"\b(\w+)\._[a-z]\w*", text) if m not in exempt]
        assert not private, f"{path.name} uses private members of {sorted(set(private))}"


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
