"""The package's import layers (issue 24): no circle between packages, no upward import.

:data:`LAYERS` is the one place where the intended order is written down (README's
"Architecture" and the docstring of ``sioc/__init__.py``, the docs' top-level API page,
describe it; :func:`test_the_documented_order_is_the_order_of_layers` keeps them in step).  Every module of ``src/sioc`` is parsed
with :mod:`ast` (nothing is imported); every ``import`` / ``from ... import`` counts, at
module level or inside a function, absolute or relative.  A module belongs to the package
named by its first component below ``sioc`` (``sioc.compiled.binder`` -> ``compiled``,
``sioc.cli`` -> ``cli``); ``sioc/__init__.py`` itself is ``__init__``.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "sioc"

#: sioc's layers, lowest first.  A package may import from its own layer and the ones
#: before it, never from a later one; packages of one layer must not import each other in
#: a circle.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors",),                      # base utilities: the exception hierarchy
    ("results", "interfaces"),        # Result (NPZ/CSV/JSON), PlantState / Plant / Controller protocols
    ("model",),                       # bodies, joints, forces, outputs -> Model (plain data)
    ("compiled",),                    # Model -> CompiledModel: CasADi AD + generated C
    ("dynamics", "lcp", "testing"),   # the public dynamics API, the standalone LCP/QP, test helpers
    ("integrators",),                 # the symplectic step, simulate()
    ("controllers",),                 # SymplecticIOC, references, baselines, the psi Jacobian
    ("plants",),                      # InternalPlant, JointSpacePlant, MujocoPlant
    ("analysis",),                    # symplecticity and closed-loop analyses of any model
    ("robots",),                      # the paper's robots (and eq 55's disturbance) as plain data
    ("experiments",),                 # the generic closed loop, metrics, plots, track
    ("studies",),                     # parameter sweeps / Monte-Carlo studies
    ("reproduce",),                   # the paper's reproductions (sec. V, figures, tables)
    ("cli",),                         # the command line
    ("__init__",),                    # the package's top __init__ (re-exports)
)

RANK = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of src/sioc."""
    out = {}
    for path in sorted(SRC.rglob("*.py")):
        parts = ("sioc",) + path.relative_to(SRC).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _unit(module: str) -> str:
    """The package (layer unit) of a dotted name inside sioc."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _imports(module: str, path: Path):
    """(line, imported sioc module) for every import in ``module``, at any depth."""
    is_package = path.name == "__init__.py"
    package = module.split(".") if is_package else module.split(".")[:-1]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == "sioc" or alias.name.startswith("sioc."):
                    yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not (target == "sioc" or target.startswith("sioc.")):
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                # ``from sioc.x import y``: the module sioc.x.y if it is one, else a name of sioc.x
                yield node.lineno, sub if sub in MODULES else target


def _edges():
    """[(importing module, line, imported module, from-unit, to-unit)] across packages."""
    out = []
    for module, path in MODULES.items():
        for line, target in _imports(module, path):
            a, b = _unit(module), _unit(target)
            if a != b:
                out.append((module, line, target, a, b))
    return sorted(set(out))


EDGES = _edges()


def _where(edge) -> str:
    module, line, target, a, b = edge
    return f"{MODULES[module].relative_to(SRC.parent)}:{line}: {module} imports {target} ({a} -> {b})"


def test_layers_name_every_package_once():
    listed = [name for layer in LAYERS for name in layer]
    assert len(listed) == len(set(listed)), f"a package is listed twice in LAYERS: {listed}"
    found = {_unit(m) for m in MODULES}
    missing = sorted(found - set(listed))
    stale = sorted(set(listed) - found)
    assert not missing, f"packages of src/sioc without a layer (add them to LAYERS): {missing}"
    assert not stale, f"LAYERS names packages that src/sioc does not have: {stale}"


def test_no_import_from_a_lower_layer_to_a_higher_one():
    upward = [e for e in EDGES if e[3] in RANK and e[4] in RANK and RANK[e[3]] < RANK[e[4]]]
    assert not upward, ("imports from a lower layer to a higher one (see LAYERS):\n"
                        + "\n".join(_where(e) for e in upward))


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of ``graph`` with more than one package."""
    def reach(node):
        seen, todo = set(), [node]
        while todo:
            for nxt in graph.get(todo.pop(), ()):
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return seen
    reachable = {node: reach(node) for node in graph}
    out = []
    for node in sorted(graph):
        comp = sorted(n for n in graph if n == node or (n in reachable[node] and node in reachable.get(n, ())))
        if len(comp) > 1 and comp not in out:
            out.append(comp)
    return out


def test_no_circle_between_packages():
    graph: dict[str, set[str]] = {}
    for e in EDGES:
        graph.setdefault(e[3], set()).add(e[4])
    circles = _circles(graph)
    if circles:
        lines = []
        for comp in circles:
            lines.append(f"circle between the packages {', '.join(comp)}:")
            lines += ["  " + _where(e) for e in EDGES if e[3] in comp and e[4] in comp]
        pytest.fail("\n".join(lines))


def test_the_checker_sees_function_level_and_relative_imports():
    """The parser itself: an import inside a function, relative, is an edge."""
    src = SRC / "studies" / "case.py"
    found = set(t for _, t in _imports("sioc.studies.case", src))
    assert "sioc.experiments.closed_loop" in found       # ``from ..experiments.closed_loop import`` in a function
    assert _unit("sioc.cli") == "cli" and _unit("sioc") == "__init__"


def _documented_order(text: str) -> list[str]:
    """The packages named ``sioc.<name>`` in ``text``, in the order of their first mention."""
    seen = []
    for name in re.findall(r"\bsioc\.(\w+)", text):
        if name in RANK and name not in seen:
            seen.append(name)
    return seen


@pytest.mark.parametrize("where", ["README.md", "src/sioc/__init__.py"])
def test_the_documented_order_is_the_order_of_layers(where):
    text = (ROOT / where).read_text()
    if where == "README.md":
        text = text[text.index("## Architecture"):]
        text = text[:text.index("```", text.index("```") + 3)]          # the layer diagram
    else:
        text = ast.get_docstring(ast.parse(text))
    order = _documented_order(text)
    expected = [name for layer in LAYERS for name in layer if name != "__init__"]
    assert sorted(order) == sorted(expected), f"{where} names {order}, LAYERS has {expected}"
    ranks = [RANK[name] for name in order]
    assert ranks == sorted(ranks), f"{where} lists the layers as {order}, LAYERS as {expected}"
