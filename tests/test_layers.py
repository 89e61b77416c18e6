"""The package's layers read bottom-up, and stay that way.

data -> identification -> model -> discrepancy (generic) -> quadcopter (the system) -> cli.
Every ``import`` statement of every module (at the top or inside a function) is parsed with
``ast`` and resolved to the sindyjax subpackage it reaches; a module may import its own layer
and the layers below it, never one above. The moved quadcopter names stay reachable from
``sindyjax.model`` through a lazy, warning ``__getattr__`` (not an import statement).
"""

from __future__ import annotations

import ast
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import sindyjax as sj

PACKAGE = Path(sj.__file__).parent

#: Rank of each top-level part of the package: a module may import ranks <= its own.
RANK = {
    "_typing": 0,
    "_status": 0,
    "_precision": 0,
    "_lazy": 0,
    "_host": 0,
    "_jit": 0,
    "data": 1,
    "identification": 2,
    "model": 3,
    "discrepancy": 4,
    "quadcopter": 5,
    "datasets": 5,
    "_paper": 5,
    "plotting": 5,
    "cli": 6,
    "_discover": 6,  # ``sindyjax.discover``: the generic engine or the quadcopter's
    "__init__": 6,  # ``import sindyjax`` pulls in everything: only the CLI may
}

#: Known violations that another branch is removing, as (module file, imported part), each with
#: its owner; delete an entry once the fix is merged. Empty: model/_refine.py's imports of the
#: paper's library were the last ones (removed by "refine").
ALLOWED: set[tuple[str, str]] = set()


def _part(path: Path) -> str:
    """The top-level part a module belongs to (``model`` for model/_riccati.py)."""
    rel = path.relative_to(PACKAGE)
    if rel.parts == ("__init__.py",):
        return "__init__"
    return rel.parts[0].removesuffix(".py")


def _imported_parts(path: Path):
    """(line, part) for every sindyjax part imported anywhere in ``path``."""
    rel = path.relative_to(PACKAGE)
    # The dotted package of this module, e.g. ("model",) for model/_refine.py.
    here = ("sindyjax",) + rel.parts[:-1]
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name.split(".") for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = list(here[: len(here) - node.level + 1]) if node.level else []
            mod = base + (node.module.split(".") if node.module else [])
            # ``from .. import quadcopter`` names a subpackage in the alias.
            targets = [mod + [a.name] for a in node.names] if len(mod) == 1 else [mod]
        else:
            continue
        for t in targets:
            if t[0] != "sindyjax":
                continue
            part = t[1] if len(t) > 1 else "__init__"
            if part == "__version__":
                part = "__init__"
            yield node.lineno, part


def _violations():
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = str(path.relative_to(PACKAGE))
        own = _part(path)
        for line, part in _imported_parts(path):
            if part not in RANK:
                out.append(f"{rel}:{line} imports unknown part sindyjax.{part} (add it to RANK)")
            elif RANK[part] > RANK[own] and (rel, part) not in ALLOWED:
                out.append(f"{rel}:{line} ({own}) imports sindyjax.{part}, a layer above it")
    return out


def test_every_part_of_the_package_has_a_layer():
    parts = {_part(p) for p in PACKAGE.rglob("*.py")}
    assert parts <= set(RANK), f"unranked parts: {sorted(parts - set(RANK))}"


def test_no_module_imports_a_layer_above_its_own():
    assert _violations() == []


def test_the_checker_sees_top_level_function_level_and_relative_imports(tmp_path, monkeypatch):
    """The check must fail on each way of writing the inverted import (a checker that cannot
    fail proves nothing)."""
    fake = tmp_path / "sindyjax"
    (fake / "model").mkdir(parents=True)
    (fake / "__init__.py").write_text("")
    cases = {
        "a.py": "from ..quadcopter import _library\n",
        "b.py": "def f():\n    from ..quadcopter._library import paper_mask\n",
        "c.py": "from .. import quadcopter\n",
        "d.py": "import sindyjax.cli._main\n",
        "e.py": "import sindyjax\n",
        "ok.py": "from .._typing import Array\nfrom ..data import Flight\nimport numpy\n",
    }
    for name, text in cases.items():
        (fake / "model" / name).write_text(text)
    monkeypatch.setitem(globals(), "PACKAGE", fake)
    bad = {v.split(":")[0] for v in _violations()}
    assert bad == {f"model/{n}" for n in cases if n != "ok.py"}


@pytest.mark.parametrize(
    "name",
    ["design_lqr", "fly_closed_loop", "physical_parameters", "paper_model", "fit_paper_model"],
)
def test_moved_names_still_import_from_model_with_a_deprecation_warning(name):
    with pytest.warns(DeprecationWarning, match=f"sindyjax.quadcopter.{name}"):
        old = getattr(sj.model, name)
    assert old is getattr(sj.quadcopter, name)
    # The top-level names are the quadcopter's, without a warning.
    if hasattr(sj, name):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert getattr(sj, name) is old


def test_model_has_no_other_lazy_names():
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        _ = sj.model.no_such_name


@pytest.mark.parametrize("name", ["catalogue", "register_effect", "DiscoveryReport", "Signals"])
def test_quadcopter_discovery_names_still_read_from_discrepancy_with_a_warning(name):
    with pytest.warns(DeprecationWarning, match=f"sindyjax.quadcopter.discovery.{name}"):
        old = getattr(sj.discrepancy, name)
    assert old is getattr(sj.quadcopter.discovery, name)


def test_the_generic_engine_imports_nothing_of_a_system():
    """Every module of sindyjax/discrepancy/ reaches only the generic layers below it."""
    for path in sorted((PACKAGE / "discrepancy").glob("*.py")):
        parts = {part for _, part in _imported_parts(path)}
        assert parts <= {
            "_lazy",
            "_jit",
            "_typing",
            "_status",
            "_precision",
            "data",
            "identification",
            "model",
            "discrepancy",
        }, (path.name, parts)


#: The STLSQ engine's modules, one concern each (entry, routes, solves, iterations, batching).
STLSQ_ENGINE = ("_stlsq", "_routes", "_solves", "_threshold_loop", "_batched")


def test_no_module_of_the_identification_layer_is_over_500_lines():
    """The sweeps too: their public calls, their noisy problems and their chunked fits are
    modules of their own."""
    for path in sorted((PACKAGE / "identification").glob("*.py")):
        lines = path.read_text().count("\n")
        assert lines <= 500, f"{path.name} has {lines} lines"


def test_the_stlsq_engine_is_split_by_concern_into_modules_a_reader_can_hold():
    """No module of the STLSQ engine is over 500 lines, and the pieces import downwards only
    (solves <- routes, loop <- batching <- entry): no cycle among them."""
    folder = PACKAGE / "identification"
    order = {
        name: k
        for k, name in enumerate(("_solves", "_routes", "_threshold_loop", "_batched", "_stlsq"))
    }
    for name in STLSQ_ENGINE:
        path = folder / f"{name}.py"
        lines = path.read_text().count("\n")
        assert lines <= 500, f"{name}.py has {lines} lines"
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module in order:
                assert order[node.module] < order[name], f"{name} imports {node.module}"


def test_the_command_lines_program_store_stays_in_the_command_line():
    """The package declares its programs with ``sindyjax._jit`` (plain jit plus a hook), which
    imports nothing of the package; only ``sindyjax/cli/`` imports the on-disk store, and a
    library user's ``import sindyjax`` and fit neither load it nor install anything."""
    assert {part for _, part in _imported_parts(PACKAGE / "_jit.py")} == set()
    for path in sorted(PACKAGE.rglob("*.py")):
        if _part(path) == "cli":
            continue
        text = path.read_text()
        assert "_programs" not in text.replace("sindyjax/cli/_programs.py", ""), path
    code = (
        "import sys, numpy as np, sindyjax as sj\n"
        "from sindyjax import _jit\n"
        "t = np.linspace(0, 1, 50); x = np.stack([np.exp(-t), np.exp(-2 * t)], 1)\n"
        "sj.fit(x, sj.polynomial_library(1, n_states=2), t=t)\n"
        "print('sindyjax.cli._programs' in sys.modules, _jit.installed())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "None"], out.stderr


def test_no_module_reaches_into_jax_internals():
    """``jax._src`` is JAX's private tree: nothing imports from it (moved names break a
    release later, without a deprecation)."""
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            assert not any(n.startswith("jax._src") for n in names), path
