"""Defaults in one place: no signature repeats a value of :mod:`piezobench.defaults`, and every one is read.

The check reads the package's source with :mod:`ast` (of the package only ``piezobench.defaults`` is
imported; nothing depends on the environment or on the order of the files). A keyword default "repeats" a default of ``piezobench.defaults`` when it is a number or
string literal equal to that default's value and the parameter means the same thing: its name is the
default's name or the default's name ends with ``_<name>`` (``deadband_V`` ~ ``PREISACH_DEADBAND_V``), or
the package binds the same parameter name to that default elsewhere (``n_elements=D.FE_ELEMENTS``
somewhere makes ``n_elements=16`` a repeat everywhere). Equal values of unrelated parameters
(``jobs=1`` and ``SENSOR_SEED = 1``) are not repeats.

Signatures are function and lambda parameters, class-level fields (dataclasses, named tuples) and the
command line's ``add_argument("--name", default=...)`` options.
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

from piezobench import defaults as D

#: the subpackages whose modules are checked (the installed namespace: see pyproject.toml)
PACKAGES = ("piezobench", "piezobench.models", "piezobench.testbench", "piezobench.fmus", "piezobench.scenarios")

#: repeats left on purpose, as (file name, function or class, parameter)
ALLOWED: set = set()

DEFAULTS = {name: value for name, value in vars(D).items() if name.isupper()}


def _modules() -> list[Path]:
    files = []
    for package in PACKAGES:
        folder, = importlib.util.find_spec(package).submodule_search_locations
        files += sorted(Path(folder).rglob("*.py"))
    return files


def _trees() -> dict[Path, ast.Module]:
    return {path: ast.parse(path.read_text(encoding="utf-8"), str(path)) for path in _modules()}


def _default_name(node: ast.AST, imported: set[str]) -> str | None:
    """The defaults.py name ``node`` reads (``D.X``, ``defaults.X``, an imported ``X``, ``_f(D.X, ...)``)."""
    if isinstance(node, ast.Call) and node.args:
        node = node.args[0]
    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in ("D", "defaults"):
        return node.attr if node.attr in DEFAULTS else None
    if isinstance(node, ast.Name) and node.id in imported:
        return node.id
    return None


def _imported_defaults(tree: ast.Module) -> set[str]:
    return {alias.asname or alias.name for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module == "piezobench.defaults"
            for alias in node.names if alias.name in DEFAULTS}


def _option_dest(call: ast.Call) -> str | None:
    """The parameter name of an ``add_argument("--some-name", ...)`` call (argparse's ``dest``)."""
    longs = [a.value for a in call.args if isinstance(a, ast.Constant) and isinstance(a.value, str)
             and a.value.startswith("--")]
    return longs[0][2:].replace("-", "_") if longs else None


def _signatures(tree: ast.Module):
    """Every (owner, parameter name, default node) of the module's signatures."""
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            a = node.args
            positional = a.posonlyargs + a.args
            pairs = list(zip(positional[len(positional) - len(a.defaults):], a.defaults))
            pairs += [(arg, d) for arg, d in zip(a.kwonlyargs, a.kw_defaults) if d is not None]
            for arg, default in pairs:
                yield getattr(node, "name", "<lambda>"), arg.arg, default
        elif isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name) and item.value is not None:
                    yield node.name, item.target.id, item.value
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "add_argument":
            dest = _option_dest(node)
            for kw in node.keywords:
                if kw.arg == "default" and dest:
                    yield "add_argument", dest, kw.value


def _same_value(literal: object, value: object) -> bool:
    if isinstance(literal, bool) or isinstance(value, bool):
        return False
    numbers = (int, float)
    if isinstance(literal, numbers) and isinstance(value, numbers):
        return literal == value
    return isinstance(literal, str) and literal == value


def repeats(trees: dict[Path, ast.Module], allowed=frozenset()) -> list[str]:
    """One line per signature of ``trees`` that repeats a default, ``file:line owner(name=value) repeats D.X``,
    but those of ``allowed``."""
    bound: dict[str, set[str]] = {}  # parameter name -> the defaults the package binds it to
    for tree in trees.values():
        imported = _imported_defaults(tree)
        for _, name, node in _signatures(tree):
            if (default := _default_name(node, imported)) is not None:
                bound.setdefault(name, set()).add(default)
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                for kw in node.keywords:
                    if kw.arg and (default := _default_name(kw.value, imported)) is not None:
                        bound.setdefault(kw.arg, set()).add(default)
    found = []
    for path, tree in trees.items():
        if path.name == "defaults.py":
            continue
        for owner, name, node in _signatures(tree):
            if not isinstance(node, ast.Constant) or (path.name, owner, name) in allowed:
                continue
            meant = {d for d in DEFAULTS if d.lower() == name.lower() or d.lower().endswith("_" + name.lower())}
            meant |= bound.get(name, set())
            same = sorted(d for d in meant if _same_value(node.value, DEFAULTS[d]))
            if same:
                found.append(f"{path.name}:{node.lineno} {owner}({name}={node.value!r}) repeats D.{same[0]}")
    return found


def test_no_signature_repeats_a_default():
    trees = _trees()
    found = repeats(trees, ALLOWED)
    assert not found, "\n".join(found)
    assert len(repeats(trees)) == len(ALLOWED)  # no stale entry: each one still is a repeat


def test_every_default_is_read():
    read: set[str] = set()
    for path, tree in _trees().items():
        imported = _imported_defaults(tree)
        read |= imported
        for node in ast.walk(tree):
            if (name := _default_name(node, set())) is not None:
                read.add(name)
            if path.name == "defaults.py" and isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load):
                read.add(node.id)
    assert not sorted(set(DEFAULTS) - read)


def test_the_check_sees_a_repeat(tmp_path):
    # by the default's name, and by the name the package binds to a default elsewhere; not by value alone
    tree = ast.parse("from piezobench import defaults as D\n"
                     "def f(deadband_V=1e-3, n_elements=16, jobs=1, tol=1e-3): ...\n"
                     "def g(n_elements=D.FE_ELEMENTS): ...\n")
    found = repeats({tmp_path / "m.py": tree})
    assert [line.split(" repeats ")[1] for line in found] == ["D.PREISACH_DEADBAND_V", "D.FE_ELEMENTS"]
