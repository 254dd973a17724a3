"""A copy of the repository in its import layout, where `make mutants` runs mutmut.

mutmut names a mutant after its file's path (``activeteleop/services/master/tank.py`` ->
``activeteleop.services.master.tank``) and records which tests reach it under the function's
import name, so the two must agree; in the repository they do not (``services/`` is imported
as ``activeteleop.services``). The copy puts every folder where its import name says:

    activeteleop/ -> activeteleop/      protocol/ -> activeteleop/protocol/
    services/     -> activeteleop/services/   tools/ -> activeteleop/tools/
    deploy/       -> activeteleop/deploy/ and deploy/      tests/ -> tests/

and a ``pyproject.toml`` with only the tables mutmut and the tests read, so that a packaging
change does not make mutmut try every mutant again. A file is copied only when its bytes
changed (with its modification time), and a file gone from the repository goes from the copy,
so mutmut's incremental runs keep working. Its own folder (``mutants/``) is left alone.

    python -m activeteleop.tools.dev.mutation_stage [--repo .] [--to build/mutation]
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
from pathlib import Path

#: Repository folder -> folder in the copy.
LAYOUT: tuple[tuple[str, str], ...] = (
    ("activeteleop", "activeteleop"),
    ("protocol", "activeteleop/protocol"),
    ("services", "activeteleop/services"),
    ("tools", "activeteleop/tools"),
    ("deploy", "activeteleop/deploy"),
    ("deploy", "deploy"),
    ("tests", "tests"),
)
#: The pyproject tables the copy keeps: the dependencies, pytest's options, mutmut's.
PYPROJECT_TABLES = ("project", "project.optional-dependencies", "tool.pytest.ini_options",
                    "tool.mutmut")
_SKIPPED_PARTS = {"__pycache__", ".hypothesis", ".pytest_cache"}
_TABLE_HEADER = re.compile(r"^\[(?!\[)\s*([^\]]+?)\s*\]\s*(#.*)?$")


def repo_path(copy_path: str) -> str:
    """The repository's path of a file of the copy (``activeteleop/services/x.py`` ->
    ``services/x.py``), by the longest folder of LAYOUT that holds it."""
    for source_dir, target_dir in sorted(LAYOUT, key=lambda pair: -len(pair[1])):
        if copy_path == target_dir or copy_path.startswith(target_dir + "/"):
            return source_dir + copy_path[len(target_dir):]
    return copy_path


def wanted_files(repo: Path) -> dict[Path, Path]:
    """Each file of the copy (relative to it) -> its source in the repository."""
    wanted: dict[Path, Path] = {}
    for source_dir, target_dir in LAYOUT:
        root = repo / source_dir
        if not root.is_dir():
            raise FileNotFoundError(f"{root} is not a folder: is {repo} the repository?")
        for path in root.rglob("*"):
            rel = path.relative_to(root)
            if path.is_file() and not _SKIPPED_PARTS & set(rel.parts) and path.suffix != ".pyc":
                wanted[Path(target_dir) / rel] = path
    return wanted


def pyproject_subset(text: str, tables: tuple[str, ...] = PYPROJECT_TABLES) -> str:
    """The top-level tables of a pyproject text that are named in `tables`, in their order."""
    kept: list[str] = []
    keep = False
    for line in text.splitlines(keepends=True):
        header = _TABLE_HEADER.match(line)
        if header:
            keep = header.group(1) in tables
        if keep:
            kept.append(line)
    return "".join(kept)


def _write_if_changed(target: Path, data: bytes) -> bool:
    if target.is_file() and target.read_bytes() == data:
        return False
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_bytes(data)
    return True


def stage(repo: Path, dest: Path) -> tuple[int, int]:
    """Bring `dest` up to date with `repo`; returns (files copied, files removed)."""
    wanted = wanted_files(repo)
    copied = 0
    for rel, source in wanted.items():
        target = dest / rel
        if target.is_file() and target.read_bytes() == source.read_bytes():
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(source, target)
        copied += 1
    removed = 0
    for top in {Path(target_dir).parts[0] for _, target_dir in LAYOUT}:
        for path in sorted((dest / top).rglob("*"), reverse=True):
            rel = path.relative_to(dest)
            if path.is_file() and rel not in wanted and not _SKIPPED_PARTS & set(rel.parts):
                path.unlink()
                removed += 1
    subset = pyproject_subset((repo / "pyproject.toml").read_text(encoding="utf-8"))
    copied += _write_if_changed(dest / "pyproject.toml", subset.encode("utf-8"))
    return copied, removed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m activeteleop.tools.dev.mutation_stage",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--repo", type=Path, default=Path("."), help="the repository (default .)")
    parser.add_argument("--to", type=Path, default=Path("build/mutation"),
                        help="the copy (default build/mutation)")
    args = parser.parse_args(argv)
    try:
        copied, removed = stage(args.repo.resolve(), args.to.resolve())
    except FileNotFoundError as exc:
        print(f"mutation_stage: {exc}", file=sys.stderr)
        return 2
    print(f"{args.to}: {copied} files copied, {removed} removed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
