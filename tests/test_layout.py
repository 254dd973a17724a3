"""The repository's layout: top-level folders mapped to one import namespace, the package list
that ships them, and the copy in import layout where `make mutants` runs."""

from __future__ import annotations

import importlib
import os
import tomllib
from pathlib import Path

import pytest

from activeteleop import deploy
from activeteleop.tools.dev import mutation_stage

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def _package_folders() -> dict[str, Path]:
    """Import name -> folder, for every folder under a mapped one (code or data)."""
    mapping = PYPROJECT["tool"]["setuptools"]["package-dir"]
    found = {}
    for name, folder in mapping.items():
        for path in [ROOT / folder, *(ROOT / folder).rglob("*")]:
            if not path.is_dir() or {"__pycache__"} & set(path.parts):
                continue
            rel = path.relative_to(ROOT / folder)
            found[".".join([name, *rel.parts])] = path
    return found


def test_the_top_of_the_repository_holds_the_design_cards_folders():
    for folder in ("protocol", "services", "tools", "deploy", "tests", "examples"):
        assert (ROOT / folder).is_dir(), folder
    assert sorted(p.name for p in (ROOT / "activeteleop").glob("*.py")) == \
        ["__init__.py", "__main__.py", "cli.py"]


def test_tools_are_folders_by_job_with_few_loose_modules():
    loose = sorted(p.name for p in (ROOT / "tools").glob("*.py") if p.name != "__init__.py")
    assert len(loose) <= 6, loose
    for folder in ("recording", "report", "hosts", "bus", "dev", "lockstep", "launcher",
                   "bench", "experiments", "mavlink_emulator"):
        assert (ROOT / "tools" / folder / "__init__.py").is_file(), folder


def test_every_folder_of_code_or_data_is_a_listed_package_and_imports_from_its_home():
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    folders = _package_folders()
    intermediate = {"activeteleop.protocol.proto", "activeteleop.protocol.proto.activeteleop"}
    assert set(folders) - intermediate == listed
    for name, folder in folders.items():
        if (folder / "__init__.py").is_file():
            module = importlib.import_module(name)
            assert Path(module.__file__).parent == folder, name


def test_package_data_globs_match_the_files_they_ship():
    data = PYPROJECT["tool"]["setuptools"]["package-data"]
    folders = _package_folders()
    for name, globs in data.items():
        matched = [p for g in globs for p in folders[name].glob(g)]
        assert matched, (name, globs)
    shipped_stacks = {p.stem for p in (ROOT / "deploy").glob("*.toml")}
    assert {"sim", "px4-emulator", "replay-estimator"} <= shipped_stacks


def test_a_stack_is_found_by_path_or_by_name_and_a_miss_lists_the_shipped_ones(tmp_path):
    assert deploy.stack_path("sim") == ROOT / "deploy" / "sim.toml"
    assert deploy.stack_path("sim.toml") == ROOT / "deploy" / "sim.toml"
    own = tmp_path / "sim.toml"
    own.write_text("")
    assert deploy.stack_path(own) == own
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        assert deploy.stack_path("sim.toml") == Path("sim.toml")
    finally:
        os.chdir(cwd)
    with pytest.raises(FileNotFoundError, match="no stack file 'deploy/simm.toml'; the shipped "
                       "stacks are .*px4-emulator.*sim"):
        deploy.stack_path("deploy/simm.toml")
    with pytest.raises(FileNotFoundError, match="no stack file 'nope'"):
        deploy.stack_path("nope")


# ---- the copy of `make mutants` ---------------------------------------------------------------
def _tree(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)


REPO_FILES = {
    "activeteleop/__init__.py": "", "activeteleop/cli.py": "main",
    "protocol/codec.py": "codec", "services/master/tank.py": "tank",
    "tools/launcher/stack.py": "stack", "deploy/sim.toml": "name = 'sim'",
    "tests/test_tank.py": "test", "services/__pycache__/x.pyc": "junk",
    "pyproject.toml": "[project]\nname = 'x'\n\n[tool.setuptools]\npackages = []\n\n"
                      "[tool.mutmut]\nsource_paths = ['activeteleop/']\n",
}


def test_the_copy_puts_each_folder_where_its_import_name_says(tmp_path):
    repo, copy = tmp_path / "repo", tmp_path / "copy"
    _tree(repo, REPO_FILES)
    copied, removed = mutation_stage.stage(repo, copy)
    files = sorted(p.relative_to(copy).as_posix() for p in copy.rglob("*") if p.is_file())
    assert files == ["activeteleop/__init__.py", "activeteleop/cli.py",
                     "activeteleop/deploy/sim.toml", "activeteleop/protocol/codec.py",
                     "activeteleop/services/master/tank.py",
                     "activeteleop/tools/launcher/stack.py", "deploy/sim.toml", "pyproject.toml",
                     "tests/test_tank.py"]
    assert (copied, removed) == (9, 0)
    assert (copy / "pyproject.toml").read_text() == \
        "[project]\nname = 'x'\n\n[tool.mutmut]\nsource_paths = ['activeteleop/']\n"


def test_the_copy_changes_only_what_changed_and_leaves_mutmuts_folder(tmp_path):
    repo, copy = tmp_path / "repo", tmp_path / "copy"
    _tree(repo, REPO_FILES)
    mutation_stage.stage(repo, copy)
    _tree(copy, {"mutants/activeteleop/services/master/tank.py": "mutated"})
    tank = copy / "activeteleop/services/master/tank.py"
    os.utime(tank, (1_000_000, 1_000_000))
    assert mutation_stage.stage(repo, copy) == (0, 0)
    assert tank.stat().st_mtime == 1_000_000
    (repo / "protocol/codec.py").write_text("codec 2")
    (repo / "tools/launcher/stack.py").unlink()
    assert mutation_stage.stage(repo, copy) == (1, 1)
    assert (copy / "activeteleop/protocol/codec.py").read_text() == "codec 2"
    assert (copy / "activeteleop/protocol/codec.py").stat().st_mtime == \
        (repo / "protocol/codec.py").stat().st_mtime
    assert not (copy / "activeteleop/tools/launcher/stack.py").exists()
    assert (copy / "mutants/activeteleop/services/master/tank.py").read_text() == "mutated"


def test_the_copy_refuses_a_folder_that_is_not_the_repository(tmp_path, capsys):
    assert mutation_stage.main(["--repo", str(tmp_path), "--to", str(tmp_path / "c")]) == 2
    assert f"{tmp_path}/activeteleop is not a folder" in capsys.readouterr().err


def test_paths_in_the_copy_map_back_to_the_repository():
    assert mutation_stage.repo_path("activeteleop/services/master/tank.py") == \
        "services/master/tank.py"
    assert mutation_stage.repo_path("activeteleop/tools/launcher/stack.py") == \
        "tools/launcher/stack.py"
    assert mutation_stage.repo_path("activeteleop/cli.py") == "activeteleop/cli.py"
    assert mutation_stage.repo_path("activeteleop/servicesx/a.py") == "activeteleop/servicesx/a.py"
    assert mutation_stage.repo_path("tests/test_x.py") == "tests/test_x.py"


def test_every_module_mutmut_mutates_is_in_the_copy():
    wanted = mutation_stage.wanted_files(ROOT)
    for path in PYPROJECT["tool"]["mutmut"]["only_mutate"]:
        assert Path(path) in wanted, path
        assert (ROOT / mutation_stage.repo_path(path)).is_file(), path
    for arg in PYPROJECT["tool"]["mutmut"]["pytest_add_cli_args_test_selection"]:
        if arg.endswith(".py"):
            assert Path(arg) in wanted, arg


def _imported_modules(folder: Path) -> dict[str, set[str]]:
    import ast

    found: dict[str, set[str]] = {}
    for path in folder.rglob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        names = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
        found[path.relative_to(ROOT).as_posix()] = names
    return found


@pytest.mark.parametrize(("folder", "below"), [
    ("protocol", ("activeteleop.protocol",)),
    ("services", ("activeteleop.protocol", "activeteleop.services")),
])
def test_layers_import_only_those_below_them(folder, below):
    for path, names in _imported_modules(ROOT / folder).items():
        ours = {n for n in names if n == "activeteleop" or n.startswith("activeteleop.")}
        outside = {n for n in ours if not n.startswith(below)}
        assert not outside, (path, sorted(outside))
