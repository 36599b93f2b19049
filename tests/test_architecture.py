"""The package layering of ARCHITECTURE.md holds: every import in cosim/ (lazy ones too) goes to an allowed package
in a lower layer, only public names cross packages, a fresh interpreter loads nothing else, and the CLI's parsers
load nothing heavy."""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "cosim"


def _layering() -> dict[str, tuple[int, set[str]]]:
    """package -> (layer, allowed packages) from ARCHITECTURE.md's table."""
    rows = {}
    for line in (ROOT / "ARCHITECTURE.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0].isdigit():
            allowed = set() if cells[2] == "-" else {"*"} if cells[2] == "*" else {c.strip() for c in
                                                                                 cells[2].split(",")}
            rows[cells[1]] = (int(cells[0]), allowed)
    return rows


def _package_of(path: Path) -> str:
    rel = path.relative_to(PACKAGE).parts
    return rel[0][:-3] if len(rel) == 1 else rel[0]


def _imports() -> list[tuple[str, str, str, tuple[str, ...]]]:
    """(file, importing package, imported package, names) for every cosim import in the package's source."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        pkg = _package_of(path)
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("cosim."):
                out.append((str(path), pkg, node.module.split(".")[1], tuple(a.name for a in node.names)))
            elif isinstance(node, ast.Import):
                out += [(str(path), pkg, a.name.split(".")[1], ()) for a in node.names if a.name.startswith("cosim.")]
    return out


def test_every_package_is_in_the_table_and_the_table_is_layered():
    layering = _layering()
    packages = {_package_of(p) for p in PACKAGE.rglob("*.py")} - {"__init__"}
    assert packages == set(layering), "ARCHITECTURE.md's table and cosim/'s packages differ"
    for pkg, (layer, allowed) in layering.items():
        for dep in allowed - {"*"}:
            assert dep in layering, f"{pkg} may import {dep!r}, which is no package"
            assert layering[dep][0] < layer, f"{pkg} (layer {layer}) may import {dep} (layer {layering[dep][0]})"


def _violations(imports, layering) -> list[str]:
    bad = []
    for path, pkg, dep, names in imports:
        if dep == pkg:
            continue
        allowed = layering[pkg][1]
        if "*" not in allowed and dep not in allowed:
            bad.append(f"{path}: {pkg} imports {dep}")
        bad += [f"{path}: imports private {dep}.{n}" for n in names if n.startswith("_")]
    return bad


def test_every_import_is_allowed_and_public():
    bad = _violations(_imports(), _layering())
    assert not bad, "\n".join(bad)


def test_the_checker_reports_upward_and_private_imports():
    layering = _layering()
    assert _violations([("m.py", "metrics", "experiment", ("simulate",))], layering) == ["m.py: metrics imports "
                                                                                           "experiment"]
    assert _violations([("p.py", "planning", "geometry", ("_trig",))], layering) == ["p.py: imports private "
                                                                                       "geometry._trig"]
    assert _violations([("c.py", "cli", "viz", ("pyplot",))], layering) == []


def _closure(layering, pkg: str) -> set[str]:
    seen, todo = set(), [pkg]
    while todo:
        for dep in layering[todo.pop()][1]:
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


@pytest.mark.parametrize("pkg", ["core", "scenario", "geometry", "sumo", "behavior", "metrics", "planning", "io",
                                 "agents", "env", "experiment", "sweep", "viz"])
def test_a_fresh_interpreter_loads_only_allowed_packages(pkg):
    """Importing every module of a package loads cosim packages of its allowed closure only."""
    layering = _layering()
    modules = sorted(".".join(("cosim", *p.relative_to(PACKAGE).with_suffix("").parts)).removesuffix(".__init__")
                     for p in (PACKAGE / pkg).rglob("*.py"))
    code = (f"import importlib, json, sys\nfor m in {modules!r}: importlib.import_module(m)\n"
            "print(json.dumps(sorted({n.split('.')[1] for n in sys.modules if n.startswith('cosim.')})))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    loaded = set(json.loads(proc.stdout.splitlines()[-1])) - {pkg}
    assert loaded <= _closure(layering, pkg), f"{pkg} loads {sorted(loaded - _closure(layering, pkg))}"


def test_cli_parsers_load_no_numerical_library():
    """``cosim --help`` builds every parser without numpy, numba, torch, SUMO or the importers."""
    code = ("import sys\nfrom cosim.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in ('numpy', 'numba', 'torch', 'libsumo', 'sumolib', 'shapely', 'cosim.io.sources') "
            "if m in sys.modules]\nprint('HEAVY', heavy)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "HEAVY []"
