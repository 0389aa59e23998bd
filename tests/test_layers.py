"""The import layers of docs/architecture.md, checked over the import graph of the source (every
``import`` and ``from ... import`` of every module, function-local ones included, parsed with ast,
nothing imported), and the one hierarchy of the project's exceptions."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"solver": "stemflex.solver", "drivers": "stemflex.drivers", "config": "stemflex.config",
            "daemon": "stemflex.daemon"}  # fmt: skip
# what each layer may import besides itself (docs/architecture.md, "Layers"); daemon.version and the
# daemon package itself are shared by every room
ALLOWED = {
    "solver": set(),
    "config": set(),
    "drivers": {"solver", "config"},
    "daemon.log": {"solver", "config", "drivers"},
    "daemon.pipeline": {"solver", "config", "drivers", "daemon.log"},
    "daemon.results": {"solver", "config", "drivers", "daemon.log", "daemon.pipeline"},
    "daemon.service": {"solver", "config", "drivers", "daemon.log", "daemon.pipeline", "daemon.results"},
    # the real-time replay drives a live service through its control socket
    # the executor that runs replays and reference runs on local processes or a Dask cluster
    "daemon.compute": {"config", "solver"},
    "daemon.replay": {"solver", "config", "drivers", "daemon.log", "daemon.pipeline", "daemon.results",
                      "daemon.service", "daemon.compute"},
    # the virtual field plays reference rows into a live daemon and scores its replays
    "daemon.field": {"solver", "config", "drivers", "daemon.log", "daemon.pipeline", "daemon.results",
                     "daemon.service", "daemon.compute"},
    # the operator's screens read a running service (its status, its control server)
    "daemon.web": {"solver", "config", "drivers", "daemon.log", "daemon.pipeline", "daemon.results",
                   "daemon.service"},
    "daemon.cli": {"solver", "config", "drivers", "daemon.log", "daemon.pipeline", "daemon.results",
                   "daemon.service", "daemon.replay", "daemon.web", "daemon.compute", "daemon.field"},
}
SHARED = {"daemon", "daemon.version"}


def _layer(module: str) -> str:
    """``stemflex.daemon.pipeline.core`` -> ``daemon.pipeline``; ``stemflex.drivers.x`` -> ``drivers``."""
    parts = module.split(".")[1:]
    if parts[0] == "daemon" and len(parts) > 1:
        return "daemon." + parts[1]
    return parts[0]


def _modules() -> dict[str, Path]:
    out = {}
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            name = ".".join((package, *rel.parts)).removesuffix(".__init__")
            out[name] = path
    return out


def _imports(path: Path, module: str) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolved against the module's package
                base = module.split(".")[: -node.level if path.name != "__init__.py" else len(module)]
                found.add(".".join([*base, *([node.module] if node.module else [])]))
            elif node.module:
                found.add(node.module)
    return {name for name in found if name == "stemflex" or name.startswith("stemflex.")}


def test_the_import_graph_keeps_the_layers() -> None:
    modules = _modules()
    assert len(modules) > 90 and "stemflex.daemon.pipeline.core" in modules  # the whole source is seen
    wrong = []
    for module, path in modules.items():
        layer = _layer(module)
        if layer in SHARED:
            continue
        for imported in _imports(path, module):
            target = _layer(imported) if imported != "stemflex" else "stemflex"
            if target != layer and target not in SHARED and target not in ALLOWED[layer]:
                wrong.append(f"{module} imports {imported} ({layer} may not import {target})")
    assert not wrong, "\n".join(wrong)


def test_the_check_sees_function_local_imports(tmp_path: Path) -> None:
    """A late import inside a function counts like one at the top (how the layers were broken before)."""
    path = tmp_path / "m.py"
    path.write_text("def f():\n    from stemflex.daemon.service.loop import Service\n    return Service\n")
    assert _imports(path, "stemflex.config.m") == {"stemflex.daemon.service.loop"}


def test_every_project_exception_derives_from_the_one_hierarchy() -> None:
    """Every exception class the project defines derives from StemflexError (solver: SolverError,
    the solver imports nothing of stemflex), directly or through another project exception."""
    import builtins

    builtin = {n for n, v in vars(builtins).items() if isinstance(v, type) and issubclass(v, BaseException)}
    bases: dict[str, list[str]] = {}
    for path in _modules().values():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef):
                names = [b.id if isinstance(b, ast.Name) else b.attr for b in node.bases
                         if isinstance(b, ast.Name | ast.Attribute)]  # fmt: skip
                bases[node.name] = names
    roots = {"StemflexError", "SolverError"}
    assert bases["StemflexError"] == ["Exception"] and bases["SolverError"] == ["Exception"]

    def reaches(name: str, targets: set[str]) -> bool:
        return any(b in targets or (b in bases and b != name and reaches(b, targets)) for b in bases[name])

    exceptions = {name for name in bases if reaches(name, builtin)} - roots
    assert {"SourceLost", "SettingsError", "RowSolveError", "CommandError"} <= exceptions
    outside = sorted(name for name in exceptions if not reaches(name, roots))
    assert not outside, f"exceptions outside StemflexError / SolverError: {outside}"
