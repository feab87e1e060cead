"""The package others adopt: ``vprfuse.*`` names, public faces that resolve, notebooks on the public faces only,
the library apart from the application (and the application's old path kept for a release), and an install beside
HuggingFace ``datasets``."""

from __future__ import annotations

import ast
import importlib
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import textwrap
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FACES = ("vprfuse", "vprfuse.datasets", "vprfuse.integrity", "vprfuse.fusion")


@pytest.mark.parametrize("face", FACES)
def test_every_public_name_resolves_and_has_a_docstring(face: str) -> None:
    mod = importlib.import_module(face)
    assert mod.__doc__
    for name in mod.__all__:
        obj = getattr(mod, name)
        if callable(obj) and not isinstance(obj, type(sys)):
            assert getattr(obj, "__doc__", None), f"{face}.{name} has no docstring"


def _imports(tree: ast.AST) -> list[str]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.append(node.module)
        elif isinstance(node, ast.Import):
            out += [a.name for a in node.names]
    return out


def test_notebooks_use_only_the_public_faces() -> None:
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")) + [ROOT / "notebooks" / "_common.py"]:
        if nb.suffix == ".ipynb":
            cells = json.loads(nb.read_text())["cells"]
            src = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
            src = "\n".join(line for line in src.splitlines() if not line.lstrip().startswith(("%", "!")))
        else:
            src = nb.read_text()
        used = [m for m in _imports(ast.parse(src)) if m.startswith("vprfuse")]
        assert used, nb
        deep = [m for m in used if m not in FACES]
        assert not deep, f"{nb.name} imports below the public faces: {deep}"


def test_the_library_never_imports_the_application() -> None:
    """``vprfuse.app`` may use every layer; ``datasets``, ``integrity`` and the localizer's core and evaluation
    never import it (under its new name or the old ``vprfuse.fusion.app``)."""
    for folder in ("datasets", "integrity", "fusion/core", "fusion/evaluation"):
        for path in (ROOT / folder).rglob("*.py"):
            imported = _imports(ast.parse(path.read_text()))
            bad = [m for m in imported if m.startswith(("vprfuse.app", "vprfuse.fusion.app"))]
            assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


#: The modules of the application's old home, ``vprfuse.fusion.app``, each kept for a release as a shim.
OLD_APP_MODULES = (
    "cli",
    "configfile",
    "demo",
    "demo_long_route",
    "import_cmd",
    "inputs",
    "manifest",
    "outputs",
    "plots",
    "policy_choice",
    "result_bag",
    "settings_doc",
    "sweep",
)


def test_the_old_application_path_warns_and_gives_the_very_new_modules() -> None:
    shims = sorted(p.stem for p in (ROOT / "fusion" / "app").glob("*.py") if p.stem != "__init__")
    assert shims == sorted(OLD_APP_MODULES)
    code = textwrap.dedent(
        f"""
        import importlib, sys, warnings
        for name in [None, *{list(OLD_APP_MODULES)!r}]:
            old = 'vprfuse.fusion.app' + ('.' + name if name else '')
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter('always')
                mod = importlib.import_module(old)
            new = mod.__name__
            assert sys.modules[old] is mod is importlib.import_module(new), old
            said = [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)]
            assert any(f'import {{new}} instead' in s for s in said), (old, said)
            print(old, new)
        import vprfuse.fusion.app.outputs as old_outputs, vprfuse.app.outputs as new_outputs
        old_outputs.patched = 1
        assert new_outputs.patched == 1
        copies = {{id(m) for m in list(sys.modules.values()) if getattr(m, '__file__', None) == new_outputs.__file__}}
        assert len(copies) == 1, 'a second copy of a new module was loaded'
        """
    )
    run = _python(code, cwd=ROOT.parent)
    assert run.returncode == 0, run.stderr
    moved = dict(line.split() for line in run.stdout.splitlines())
    assert moved["vprfuse.fusion.app"] == "vprfuse.app"
    assert moved["vprfuse.fusion.app.cli"] == "vprfuse.app.cli"
    assert moved["vprfuse.fusion.app.import_cmd"] == "vprfuse.app.commands.import_cmd"


def test_nothing_in_the_repository_uses_the_old_application_path() -> None:
    """Only the shims themselves, the test above and pyproject.toml (which installs the shims) name
    ``vprfuse.fusion.app``."""
    listed = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if listed.returncode != 0:
        pytest.skip("not a git checkout: the tracked files are unknown")
    allowed = {"tests/test_package.py", "pyproject.toml"}
    old = "vprfuse.fusion" + ".app"
    found = [
        rel
        for rel in listed.stdout.splitlines()
        if not rel.startswith("fusion/app/")
        and rel not in allowed
        and (ROOT / rel).is_file()
        and old in (ROOT / rel).read_text(errors="replace")
    ]
    assert not found, f"{old} is still named in {found}"


def test_layers_import_one_way() -> None:
    rules = {"datasets": ("vprfuse.integrity", "vprfuse.fusion"), "integrity": ("vprfuse.fusion",)}
    for folder, banned in rules.items():
        for path in (ROOT / folder).rglob("*.py"):
            bad = [m for m in _imports(ast.parse(path.read_text())) if m.startswith(banned)]
            assert not bad, f"{folder}/{path.relative_to(ROOT / folder)} imports {bad}"


def test_declared_packages_cover_every_source_folder() -> None:
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    declared = set(cfg["packages"])
    roots = {v: k for k, v in cfg["package-dir"].items()}
    found = set()
    for folder, package in roots.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder)
            found.add(".".join([package, *rel.parts]) if rel.parts else package)
    assert found == declared


def _purelib(python: str | Path) -> str:
    code = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    return subprocess.run([str(python), "-c", code], capture_output=True, text=True, check=True).stdout.strip()


@pytest.mark.slow
def test_installs_beside_huggingface_datasets(tmp_path: Path) -> None:
    """A fresh virtual environment holding the vprfuse wheel, with HuggingFace ``datasets`` (a dev dependency)
    beside it: ``import datasets`` is HuggingFace's, ``import vprfuse`` and ``vprfuse --help`` work."""
    _require_huggingface_datasets()
    # build from a copy of the tracked files: setuptools writes build/ and *.egg-info into the source folder
    src = tmp_path / "src"
    listed = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if listed.returncode != 0:
        pytest.skip("not a git checkout: the tracked files to build from are unknown")
    for rel in listed.stdout.splitlines():
        if (ROOT / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, src / rel)
    wheel_dir = tmp_path / "wheel"
    build = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(wheel_dir),
            str(src),
        ],
        capture_output=True,
        text=True,
    )
    if build.returncode != 0:
        pytest.skip(f"the wheel could not be built here: {build.stderr.strip()[-300:]}")
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    # vprfuse's dependencies and HuggingFace datasets come from this environment, after the venv's own packages;
    # the editable install of this checkout is not on that path (its finder is only loaded from a site dir)
    Path(_purelib(py), "dependencies.pth").write_text(_purelib(sys.executable) + "\n")
    wheel = next(wheel_dir.glob("vprfuse-*.whl"))
    install = subprocess.run(
        [py, "-m", "pip", "install", "-q", "--no-deps", str(wheel)], capture_output=True, text=True
    )
    assert install.returncode == 0, install.stderr
    check = (
        "import datasets, vprfuse, vprfuse.datasets;"
        "assert hasattr(datasets, 'load_dataset'), datasets.__file__;"
        f"assert vprfuse.__file__.startswith({str(env_dir)!r}), vprfuse.__file__;"
        "assert vprfuse.datasets.Traverse.__module__ == 'vprfuse.datasets.traverse';"
        "from vprfuse.errors import VprfuseError"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    run = subprocess.run([py, "-c", check], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert run.returncode == 0, run.stderr
    cli = subprocess.run([env_dir / "bin" / "vprfuse", "--help"], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert cli.returncode == 0 and "usage: vprfuse" in cli.stdout, cli.stderr


def _require_huggingface_datasets() -> None:
    # not importorskip: from the repository root (pytest's sys.path[0]) "datasets" is this project's folder
    try:
        importlib.metadata.version("datasets")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("HuggingFace datasets is not installed (pip install -e '.[dev]')")


def _python(code: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd, env=env)


@pytest.mark.parametrize("name", ["datasets", "integrity.monitor", "fusion.core.observe"])
def test_a_bare_import_of_a_source_folder_fails_with_one_line(name: str) -> None:
    run = _python(f"import {name}", cwd=ROOT)  # python -c puts the current folder first on sys.path
    assert run.returncode != 0
    top = name.partition(".")[0]
    last = run.stderr.strip().splitlines()[-1]
    assert last.startswith(f"ImportError: '{top}' here is vprfuse's source folder {ROOT / top}"), run.stderr
    assert f"import 'vprfuse.{top}' instead" in last, last


def test_the_package_names_work_from_the_repository_root() -> None:
    code = (
        "import sys, vprfuse.datasets, vprfuse.integrity, vprfuse.fusion;"
        "from vprfuse.integrity.monitor import Monitor;"
        "assert vprfuse.integrity.Monitor is Monitor;"
        "assert vprfuse.datasets.Traverse.__module__ == 'vprfuse.datasets.traverse';"
        "assert vprfuse.fusion.localize.__module__ == 'vprfuse.fusion.core.localize';"
        "assert not {'datasets', 'integrity', 'fusion'} & set(sys.modules), 'a second copy was loaded'"
    )
    run = _python(code, cwd=ROOT)
    assert run.returncode == 0, run.stderr


@pytest.mark.slow
def test_huggingface_datasets_imports_where_the_root_is_not_first(tmp_path: Path) -> None:
    _require_huggingface_datasets()
    code = (
        f"import sys; sys.path.append({str(ROOT)!r}); import datasets;"
        "assert hasattr(datasets, 'load_dataset'), datasets.__file__; print(datasets.__file__)"
    )
    run = _python(code, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert Path(run.stdout.strip()) != ROOT / "datasets" / "__init__.py", run.stdout


@pytest.mark.parametrize("face", FACES)
def test_type_checking_imports_and_the_lazy_exports_agree(face: str) -> None:
    """Each public face names, under ``if TYPE_CHECKING:``, exactly what it loads lazily, from the same place."""
    mod = importlib.import_module(face)
    tree = ast.parse(Path(mod.__file__).read_text())
    blocks = [n for n in tree.body if isinstance(n, ast.If) and ast.unparse(n.test) == "TYPE_CHECKING"]
    assert len(blocks) == 1, f"{face}: one 'if TYPE_CHECKING:' block expected"
    seen: dict[str, str] = {}
    for node in ast.walk(blocks[0]):
        if isinstance(node, ast.ImportFrom):
            for alias in node.names:
                name = alias.asname or alias.name
                assert name not in seen, f"{face}: {name} imported twice"
                seen[name] = f"{node.module}.{alias.name}"
    expected = {}
    for name, target in mod._EXPORTS.items():
        module, _, attr = target.partition(":")
        expected[name] = module if target.endswith(":") else f"{module}.{attr or name}"
    assert seen == expected
    assert set(mod.__all__) - {"__version__"} == set(seen)
    for name, dotted in seen.items():  # and what a checker is shown is the object the run time gives
        parent, _, leaf = dotted.rpartition(".")
        assert getattr(mod, name) is getattr(importlib.import_module(parent), leaf), f"{face}.{name}"


def test_inference_loads_no_training_code() -> None:
    """The localization core reaches the checks and the features through their own modules: loading it (and
    running the checks) imports neither training nor model selection, and selection does not import training."""
    code = (
        "import sys, vprfuse.fusion.core.observe, vprfuse.fusion.core.localize, vprfuse.integrity.checks;"
        "import vprfuse.integrity.pair_features;"
        "loaded = sorted(m for m in sys.modules if m.startswith('vprfuse.integrity.'));"
        "bad = [m for m in loaded if m.endswith(('.training', '.selection'))];"
        "assert not bad, bad;"
        "import vprfuse.integrity.selection;"
        "assert 'vprfuse.integrity.training' not in sys.modules, 'selection imports training'"
    )
    run = _python(code, cwd=ROOT.parent)
    assert run.returncode == 0, run.stderr
    from vprfuse.integrity import checks, pair_features, report, training

    for name in ("check_pair", "check_tolerance", "check_monitor_fits"):  # still importable from training
        assert getattr(training, name) is getattr(checks, name)
    assert training.pair_features is pair_features.pair_features
    assert training.TrainingReport is report.TrainingReport
