"""The table of `make mutants`: mutmut's results per module, with the survivors we explain.

mutmut keeps one ``<module>.py.meta`` JSON file per mutated module under ``mutants/`` (of the
staged copy, activeteleop.tools.dev.mutation_stage; the table names the repository's files), with an
exit code per mutant (0: survived, 1: killed, ...; mutmut.stats maps them). This reads them and
prints, per module, the mutants tried, killed (a test failed, or it timed out), survived, and
those no test reaches; then the survivors that ``tests/mutation_survivors.toml`` does not
explain. Each entry there names a mutant and says why it may live: ``equivalent: ...`` (no
input can tell it from the original) or ``kept: ...`` (left on purpose, with the reason).

    python -m activeteleop.tools.dev.mutation_report [--mutants DIR] [--json F] [--markdown]

Exits 1 when a survivor is unexplained. An explanation whose mutant no longer survives (stale)
is listed but does not fail: a test that fails by chance under the load of many workers (the
launcher's, which time processes) can kill an equivalent mutant in one run and not the next.
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

from activeteleop.tools.dev.mutation_stage import repo_path

SURVIVORS_FILE = Path("tests/mutation_survivors.toml")
REASON_KINDS = ("equivalent:", "kept:")


@dataclass
class ModuleResult:
    module: str
    killed: int = 0
    survived: int = 0
    no_tests: int = 0
    timeout: int = 0
    not_checked: int = 0
    other: int = 0
    survivors: list[str] = field(default_factory=list)

    @property
    def tried(self) -> int:
        return self.killed + self.timeout + self.survived + self.no_tests + self.other

    @property
    def survival(self) -> float:
        """Survivors (no test reached them, or none failed) per mutant tried."""
        return (self.survived + self.no_tests) / self.tried if self.tried else 0.0


def _status_names() -> dict:
    from mutmut.stats import status_by_exit_code

    return status_by_exit_code


def collect(mutants_dir: Path) -> list[ModuleResult]:
    """One result per ``*.py.meta`` file under mutants_dir, sorted by module path."""
    status_of = _status_names()
    results = []
    for meta_path in sorted(mutants_dir.rglob("*.py.meta")):
        module = repo_path(meta_path.relative_to(mutants_dir).as_posix().removesuffix(".meta"))
        exit_codes = json.loads(meta_path.read_text())["exit_code_by_key"]
        result = ModuleResult(module)
        counts = Counter()
        for name, code in sorted(exit_codes.items()):
            status = status_of[code]
            counts[status] += 1
            if status in ("survived", "no tests"):
                result.survivors.append(name)
        result.killed = counts.pop("killed", 0)
        result.survived = counts.pop("survived", 0)
        result.no_tests = counts.pop("no tests", 0)
        result.timeout = counts.pop("timeout", 0)
        result.not_checked = counts.pop("not checked", 0)
        result.other = sum(counts.values())
        results.append(result)
    return results


def load_explanations(path: Path) -> dict[str, str]:
    """{mutant name: reason}; a reason must start with one of REASON_KINDS."""
    if not path.exists():
        return {}
    table = tomllib.loads(path.read_text()).get("survivors", {})
    for name, reason in table.items():
        if not (isinstance(reason, str) and reason.startswith(REASON_KINDS)):
            raise ValueError(f"{path}: survivors.{name!r}: the reason must start with "
                             f"{' or '.join(REASON_KINDS)}, got {reason!r}")
    return dict(table)


def table(results: list[ModuleResult], markdown: bool) -> str:
    header = ("module", "mutants", "killed", "timeout", "survived", "no tests", "survival")
    rows = [(r.module, r.tried, r.killed, r.timeout, r.survived, r.no_tests,
             f"{100 * r.survival:.1f} %") for r in results]
    total = ModuleResult("total", sum(r.killed for r in results),
                         sum(r.survived for r in results), sum(r.no_tests for r in results),
                         sum(r.timeout for r in results), other=sum(r.other for r in results))
    rows.append(("total", total.tried, total.killed, total.timeout, total.survived,
                 total.no_tests, f"{100 * total.survival:.1f} %"))
    if markdown:
        lines = ["| " + " | ".join(header) + " |",
                 "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
        lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
        return "\n".join(lines)
    widths = [max(len(str(row[i])) for row in [header, *rows]) for i in range(len(header))]
    fmt = "  ".join(f"{{:<{w}}}" if i == 0 else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join(fmt.format(*row) for row in [header, *rows])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m activeteleop.tools.dev.mutation_report",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--mutants", type=Path, default=Path("build/mutation/mutants"),
                        help="mutmut's folder (default: build/mutation/mutants)")
    parser.add_argument("--survivors", type=Path, default=SURVIVORS_FILE,
                        help=f"the explained survivors (default: {SURVIVORS_FILE})")
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    parser.add_argument("--markdown", action="store_true", help="the table as Markdown")
    args = parser.parse_args(argv)
    if not args.mutants.is_dir():
        parser.error(f"{args.mutants} is not a folder: run `make mutants` (or `mutmut run`)")
    results = collect(args.mutants)
    if not results:
        parser.error(f"no mutmut results (*.py.meta) under {args.mutants}")
    try:
        explanations = load_explanations(args.survivors)
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        parser.error(str(exc))
    survivors = {name for r in results for name in r.survivors}
    unexplained = sorted(survivors - set(explanations))
    stale = sorted(set(explanations) - survivors)
    print(table(results, args.markdown))
    kinds = Counter(explanations[name].split(":", 1)[0] for name in survivors & set(explanations))
    print(f"\n{len(survivors)} survivors, {len(survivors) - len(unexplained)} explained in "
          f"{args.survivors} ({kinds['equivalent']} equivalent, {kinds['kept']} kept)")
    for name in unexplained:
        print(f"  unexplained: {name}   (cd {args.mutants.parent} && mutmut show {name})")
    for name in stale:
        print(f"  stale explanation (it no longer survives; remove it if it stays so): {name}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "modules": [asdict(r) | {"tried": r.tried, "survival": r.survival}
                        for r in results],
            "unexplained": unexplained, "stale": stale,
        }, indent=1))
    return 1 if unexplained else 0


if __name__ == "__main__":
    sys.exit(main())
