"""The shape of the source at git revisions: lines, the largest class and function, the build walk.

Usage::

    python -m benchmarks.code_shape 0c51c15 5cbcee4 HEAD

For each revision (read with ``git show``; the working tree is not touched): the physical lines
under ``src/tactile_zoo``, the largest class and the largest function (lines, ``file:line``),
and the build walk of ``training/act.py``: ``config`` followed from ``build_policy``
(``make_policy``) through every ``tactile_zoo`` function it is passed to (an argument naming
it or a local derived from it; calls resolved statically through each module's imports), the
modules in the order the walk enters them, each module it enters more than once (marked
``leaf`` when the walk goes on from it into no other module: a shared helper such as
``validation``, entered from each component that checks something), and the back-and-forths
(a module entered again while the walk is still inside it, ``a -> b -> a``).
"""

from __future__ import annotations

import argparse
import ast
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

PACKAGE = "src/tactile_zoo"
WALK_ROOTS = ("make_policy", "build_policy")


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], check=True, capture_output=True, text=True).stdout


def sources(rev: str) -> dict[str, str]:
    """``module name -> source`` of every ``.py`` file under ``src/tactile_zoo`` at ``rev``."""
    out = {}
    for path in _git("ls-tree", "-r", "--name-only", rev, PACKAGE).split():
        if path.endswith(".py"):
            parts = Path(path).relative_to("src").with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = _git("show", f"{rev}:{path}")
    return out


@dataclass
class Shape:
    lines: int = 0
    largest_class: tuple[int, str] = (0, "")
    largest_function: tuple[int, str] = (0, "")
    walk: list[str] = field(default_factory=list)
    revisits: dict[str, int] = field(default_factory=dict)
    shared: dict[str, list[str]] = field(default_factory=dict)
    back_and_forth: list[str] = field(default_factory=list)
    leaves: set[str] = field(default_factory=set)


def _span(node: ast.AST) -> int:
    return int(getattr(node, "end_lineno", 0)) - int(getattr(node, "lineno", 0)) + 1


def _functions(tree: ast.Module) -> dict[str, ast.FunctionDef | ast.AsyncFunctionDef]:
    return {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)}


def _imports(module: str, tree: ast.Module, known: set[str]) -> dict[str, tuple[str, str]]:
    """Local name -> (module, attribute) for ``from X import name`` of tactile_zoo modules."""
    out = {}
    is_package = any(k.startswith(module + ".") for k in known)
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            for alias in node.names:
                out[alias.asname or alias.name] = (target, alias.name)
    return out


def _resolve(
    module: str, name: str, trees: dict[str, ast.Module], seen: int = 0
) -> tuple[str, str] | None:
    """Follow re-exports (``from .x import name`` in a package) to the defining module."""
    tree = trees.get(module)
    if tree is None or seen > 5:
        return None
    if name in _functions(tree) or any(
        isinstance(n, ast.ClassDef) and n.name == name for n in tree.body
    ):
        return module, name
    imported = _imports(module, tree, set(trees)).get(name)
    return _resolve(*imported, trees, seen + 1) if imported else None


def _names(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}


def _tracked(node: ast.FunctionDef | ast.AsyncFunctionDef) -> set[str]:
    """The names of ``node`` that hold the followed value: its parameters (each was given
    something derived from it), and every local assigned from an expression naming one."""
    tracked = {a.arg for a in [*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs]}
    tracked -= {"self", "cls"}
    for stmt in ast.walk(node):
        if (
            isinstance(stmt, ast.Assign | ast.AnnAssign)
            and stmt.value is not None
            and _names(stmt.value) & tracked
        ):
            targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target]
            for t in targets:
                tracked |= _names(t)
    return tracked


def walk(
    trees: dict[str, ast.Module], module: str, function: str
) -> tuple[list[str], dict[str, int], dict[str, list[str]], list[str], set[str]]:
    """Follow the value given to ``module.function`` through the calls it is passed to (an
    argument naming it or a local derived from it), depth first. Returns the modules in the
    order the walk enters them; per module entered more than once, how many times (a module
    reached from two callers, or one caller reaching two of its names, counts each entry); per
    module entered from more than one other module, those callers; and the back-and-forths,
    ``a -> b -> a`` chains where a module is entered again while it is still on the call
    stack; and the leaves, modules from which the walk enters no other module."""
    order: list[str] = []
    callers: dict[str, set[str]] = {}
    back_and_forth: list[str] = []
    done: set[tuple[str, str]] = set()
    onward: set[str] = set()

    def visit(mod: str, fn: str, caller: str | None, stack: tuple[str, ...]) -> None:
        if (mod, fn) in done:
            return
        done.add((mod, fn))
        if mod != caller:
            order.append(mod)
            callers.setdefault(mod, set()).add(caller or "")
            if mod in stack:
                chain = stack[stack.index(mod) :] + (mod,)
                back_and_forth.append(" -> ".join(short(m) for m in chain))
            stack = (*stack, mod)
        tree = trees[mod]
        node = _functions(tree).get(fn)
        if node is None:  # a class: its __init__
            cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == fn)
            node = next(
                (n for n in cls.body if isinstance(n, ast.FunctionDef) and n.name == "__init__"),
                None,
            )
            if node is None:
                return
        imports, tracked = _imports(mod, tree, set(trees)), _tracked(node)
        for call in ast.walk(node):
            if not isinstance(call, ast.Call) or not isinstance(call.func, ast.Name):
                continue
            passed = set().union(*(_names(a) for a in [*call.args, *call.keywords]))
            if not passed & tracked:
                continue
            resolved = _resolve(*imports.get(call.func.id, (mod, call.func.id)), trees)
            if resolved is not None and resolved[0].startswith("tactile_zoo"):
                if resolved[0] != mod:
                    onward.add(mod)
                visit(*resolved, mod, stack)

    visit(module, function, None, ())
    counts = Counter(order)
    shared = {m: sorted(short(c) for c in cs) for m, cs in callers.items() if len(cs) > 1}
    revisits = {m: n for m, n in counts.items() if n > 1}
    return order, revisits, shared, back_and_forth, set(order) - onward


def shape(rev: str) -> Shape:
    result = Shape()
    trees = {}
    for module, text in sources(rev).items():
        result.lines += len(text.splitlines())
        tree = trees[module] = ast.parse(text)
        where = module.replace(".", "/")
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                result.largest_class = max(
                    result.largest_class, (_span(node), f"{where}.py:{node.lineno} {node.name}")
                )
            elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                result.largest_function = max(
                    result.largest_function, (_span(node), f"{where}.py:{node.lineno} {node.name}")
                )
    act = trees["tactile_zoo.training.act"]
    root = next(name for name in WALK_ROOTS if name in _functions(act))
    result.walk, result.revisits, result.shared, result.back_and_forth, result.leaves = walk(
        trees, "tactile_zoo.training.act", root
    )
    return result


def short(module: str) -> str:
    return module.removeprefix("tactile_zoo.")


def _entered(module: str, leaves: set[str]) -> str:
    return short(module) + (" (leaf)" if module in leaves else "")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("revs", nargs="+", help="git revisions (commits, branches, HEAD)")
    args = parser.parse_args(argv)
    for rev in args.revs:
        s = shape(rev)
        sys.stdout.write(
            f"{rev}: {s.lines} src lines; largest class {s.largest_class[0]} lines "
            f"({s.largest_class[1]}); largest function {s.largest_function[0]} lines "
            f"({s.largest_function[1]})\n"
            f"  build walk: {' -> '.join(short(m) for m in s.walk)}\n"
            f"  modules entered more than once: "
            f"{ {_entered(m, s.leaves): n for m, n in s.revisits.items()} or 'none' }\n"
            f"  modules entered from more than one module: "
            f"{ {short(m): c for m, c in s.shared.items()} or 'none' }\n"
            f"  back-and-forths (a module entered again from below itself): "
            f"{'; '.join(s.back_and_forth) or 'none'}\n"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
