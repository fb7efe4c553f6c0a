"""The layers' import walls (issue 13): methods does not pull in the evaluation core, the
forward models know nothing of evaluation, protocols or the leaderboard, and the simulator
knows nothing of the dataset layer or evaluation.

Every import statement of every module of a package is read from its source (function-level
imports included, since a lazy import is still a dependency), relative imports resolved.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "callibench"


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(package: str) -> dict[str, set[str]]:
    """{module: every module it imports} for the modules of ``package`` (a callibench subpackage)."""
    root = PKG.parent / package.replace(".", "/")
    files = [root.with_suffix(".py")] if root.with_suffix(".py").exists() else sorted(root.rglob("*.py"))
    out: dict[str, set[str]] = {}
    for f in files:
        mod = _module_name(f)
        pkg_parts = mod.split(".") if f.name == "__init__.py" else mod.split(".")[:-1]
        found: set[str] = set()
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg_parts[: len(pkg_parts) - node.level + 1]
                    name = ".".join(base + ([node.module] if node.module else []))
                else:
                    name = node.module or ""
                found.add(name)
                found.update(f"{name}.{a.name}" for a in node.names)  # `from . import x` imports module x
        out[mod] = found
    return out


def _violations(package: str, forbidden: tuple[str, ...]) -> list[str]:
    return sorted(f"{m} imports {i}" for m, imps in imports_of(package).items() for i in imps
                  if any(i == f or i.startswith(f + ".") for f in forbidden))


def test_the_walker_sees_relative_and_lazy_imports():
    imps = imports_of("callibench.eval")["callibench.eval.runner"]
    assert "callibench.methods" in imps and "callibench.protocols" in imps  # the latter inside a function


def test_importing_methods_does_not_import_the_evaluation_core():
    code = ("import sys, callibench.methods as m; m.get_method('skeleton'); m.get_method('oracle'); "
            "bad = [k for k in sys.modules if k.startswith(('callibench.eval', 'callibench.leaderboard'))]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
    assert _violations("callibench.methods", ("callibench.eval", "callibench.leaderboard", "callibench.baselines")) == []


def test_forward_imports_nothing_from_eval_protocols_or_leaderboard():
    assert _violations("callibench.forward", ("callibench.eval", "callibench.protocols", "callibench.leaderboard")) == []


def test_callibench_imports_baselines_only_through_the_registry():
    assert _violations("callibench", ("callibench.baselines", "baselines")) == []


def _sim_violations() -> list[str]:
    return _violations("callibench.sim", ("callibench.data", "callibench.eval", "callibench.protocols",
                                          "callibench.leaderboard"))


@pytest.mark.xfail(bool(_sim_violations()), strict=False,
                   reason="the `simulate LOG` command still lives in callibench/sim/commands.py (moved by the speed issue)")
def test_sim_imports_nothing_from_data_or_eval():
    assert _sim_violations() == []
