"""The source tree's rules: tkheur/ is a library grouped by layer, and no import runs upward.

Layers, lowest first: core -> grid -> learning -> evaluation -> zoo. A module may import its own
layer and the ones below it, never one above, and never the command-line packages (train/, eval/).
The library holds no command-line code: no argparse, no process exits, no signal handlers, and no
``--flag`` in the messages it raises (it names the config field; the entry points name the flag).
"""

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LAYERS = ("core", "grid", "learning", "evaluation", "zoo")
FORBIDDEN_CALLS = ("sys.exit", "os._exit", "signal.signal")
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


def layer_of(module: str):
    """The layer index of a dotted tkheur module name (None for ``tkheur`` itself)."""
    parts = module.split(".")
    if parts[0] != "tkheur" or len(parts) < 2:
        return None
    return LAYERS.index(parts[1]) if parts[1] in LAYERS else -1


def imported_modules(tree: ast.AST, package: str):
    """(line, dotted module) of every import in ``tree``, function-local ones included."""
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            for a in n.names:
                yield n.lineno, a.name
        elif isinstance(n, ast.ImportFrom):
            base = n.module or ""
            if n.level:  # relative: resolve against the package
                base = ".".join(package.split(".")[: len(package.split(".")) - n.level + 1] + ([base] if base else []))
            for a in n.names:
                yield n.lineno, f"{base}.{a.name}" if layer_of(base) is None and base == "tkheur" else base


def layer_violations(source: str, module: str):
    """The rules ``source`` (the text of tkheur module ``module``) breaks, one line each."""
    tree = ast.parse(source)
    own = layer_of(module)
    out = []
    for line, target in imported_modules(tree, module.rsplit(".", 1)[0]):
        top = target.split(".")[0]
        if top in ("train", "eval", "tests"):
            out.append(f"{module}:{line} imports the command-line package {target}")
        elif top == "tkheur" and own is not None:
            theirs = layer_of(target)
            if theirs is None or theirs > own:
                out.append(f"{module}:{line} imports {target}, a layer above {LAYERS[own]}")
        if top == "argparse":
            out.append(f"{module}:{line} imports argparse")
    for n in ast.walk(tree):
        if isinstance(n, ast.Call):
            name = ast.unparse(n.func)
            if name in FORBIDDEN_CALLS:
                out.append(f"{module}:{n.lineno} calls {name}")
        if isinstance(n, ast.Raise) and n.exc is not None:
            for c in ast.walk(n.exc):
                if isinstance(c, ast.Constant) and isinstance(c.value, str) and FLAG.search(c.value):
                    out.append(f"{module}:{n.lineno} raises a message with the flag {FLAG.search(c.value).group(0)}")
                if isinstance(c, ast.JoinedStr):  # f"--{name}: ...": a flag made from a field's name
                    parts = c.values
                    for a, b in zip(parts, parts[1:]):
                        if (
                            isinstance(a, ast.Constant)
                            and re.search(r"(?<![\w-])--$", a.value)
                            and not isinstance(b, ast.Constant)
                        ):
                            out.append(f"{module}:{n.lineno} raises a message with a flag built from a name")
    return out


def library_modules():
    for path in sorted((REPO / "tkheur").rglob("*.py")):
        rel = path.relative_to(REPO).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield path, ".".join(parts)


def test_every_library_module_sits_in_a_layer():
    loose = [m for p, m in library_modules() if m != "tkheur" and layer_of(m) == -1]
    assert loose == [], f"modules outside the layers {LAYERS}: {loose}"
    assert not list((REPO / "tkheur").glob("*cli.py")), "command-line modules belong in train/ or eval/"


def test_no_import_runs_upward_and_no_command_line_code_in_the_library():
    problems = []
    for path, module in library_modules():
        if module == "tkheur":
            continue  # the package's public API imports from every layer
        problems += layer_violations(path.read_text(), module)
    assert problems == [], "\n".join(problems)


@pytest.mark.parametrize(
    "source, module, broken",
    [
        ("from tkheur.learning.model import HeuristicNet\n", "tkheur.grid.maps", "a layer above grid"),
        ("def f():\n    from tkheur.zoo import registry\n", "tkheur.evaluation.report", "a layer above evaluation"),
        ("from eval.cli import run_cli\n", "tkheur.zoo.ship", "command-line package"),
        ("import sys\nsys.exit(2)\n", "tkheur.core.files", "calls sys.exit"),
        ("raise ValueError('--lr: must be positive')\n", "tkheur.learning.config", "flag --lr"),
        ("import argparse\n", "tkheur.grid.fields", "imports argparse"),
        ('def f(name):\n    raise ValueError(f"--{name}: bad")\n', "tkheur.learning.config", "flag built from a name"),
    ],
)
def test_the_checker_catches_each_rule(source, module, broken):
    found = layer_violations(source, module)
    assert any(broken in f for f in found), found


def test_the_checker_accepts_imports_that_run_down():
    ok = (
        "from tkheur.grid.maps import ENVS\nfrom tkheur.core import runtime\nraise ValueError('lr: must be positive')\n"
    )
    assert layer_violations(ok, "tkheur.learning.config") == []


def test_field_errors_print_the_field_and_its_mentions_as_flags():
    from tkheur.core.errors import FieldError

    e = FieldError(
        "warmup", "must be an integer in [0, steps), got 9; see hard_maps but not steps_x", "steps", "hard_maps"
    )
    assert str(e) == "warmup: must be an integer in [0, steps), got 9; see hard_maps but not steps_x"
    assert e.as_flags() == "warmup: must be an integer in [0, --steps), got 9; see --hard-maps but not steps_x".replace(
        "warmup:", "--warmup:"
    )
    assert e.as_flags({"warmup": "--warm"}).startswith("--warm: ")
    assert (
        FieldError(None, "nothing replaced (force ships it)", "force").as_flags()
        == "nothing replaced (--force ships it)"
    )


def test_every_planted_bug_still_finds_its_code():
    """``python -m tests.mutants`` plants each bug by one exact text replacement: a file move or a
    reformat that loses the text would leave that bug unplanted, and the check of it empty."""
    from tests.mutants import MUTANTS

    stale = [
        f"{m.name} ({m.path})"
        for m in MUTANTS
        if not (REPO / m.path).exists() or m.old not in (REPO / m.path).read_text()
    ]
    assert stale == []


def long_units(source: str, name: str, max_function: int = 80, max_class: int = 250):
    """The functions over ``max_function`` lines and the classes over ``max_class`` in ``source``."""
    out = []
    for n in ast.walk(ast.parse(source)):
        size = getattr(n, "end_lineno", 0) - getattr(n, "lineno", 0) + 1
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and size > max_function:
            out.append(f"{name}:{n.lineno} def {n.name}: {size} lines")
        elif isinstance(n, ast.ClassDef) and size > max_class:
            out.append(f"{name}:{n.lineno} class {n.name}: {size} lines")
    return out


def test_no_long_functions_or_classes_outside_the_kernels():
    too_long = []
    for folder in ("tkheur", "train", "eval"):
        for path in sorted((REPO / folder).rglob("*.py")):
            too_long += long_units(path.read_text(), str(path.relative_to(REPO)))
    assert too_long == [], "\n".join(too_long)


def test_the_size_check_counts_lines():
    body = "\n".join(f"    x{i} = {i}" for i in range(81))
    assert long_units(f"def f():\n{body}\n", "m") == ["m:1 def f: 82 lines"]
    assert long_units("def f():\n    return 1\n", "m") == []


def test_a_field_written_in_braces_is_the_only_one_made_a_flag():
    from tkheur.core.errors import FieldError

    braced = FieldError("model", "no shipped model for x; pass {model} PATH", "model")
    assert str(braced) == "model: no shipped model for x; pass model PATH"
    assert braced.as_flags() == "--model: no shipped model for x; pass --model PATH"


def module_imports(sources: dict) -> dict:
    """{module: set of the modules of ``sources`` it imports}, function-local imports included;
    ``sources`` {dotted module name: text}. ``from pkg import name`` counts as importing ``pkg.name``
    where that is a module of ``sources``, else ``pkg``."""
    graph = {}
    for module, text in sources.items():
        deps = set()
        for n in ast.walk(ast.parse(text)):
            if isinstance(n, ast.Import):
                deps |= {a.name for a in n.names}
            elif isinstance(n, ast.ImportFrom) and n.module and not n.level:
                deps |= {f"{n.module}.{a.name}" if f"{n.module}.{a.name}" in sources else n.module for a in n.names}
        graph[module] = {d for d in deps if d in sources and d != module}
    return graph


def import_cycles(graph: dict) -> list:
    """The import cycles of ``graph`` ({module: imported modules}): each strongly connected component
    of more than one module, sorted (Tarjan's algorithm)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def test_no_two_modules_import_each_other():
    """No import cycle among the repo's own modules (tkheur, kernels, train, eval), function-local
    imports included: a reader can take the files in an order where each uses only what came before."""
    sources = {}
    for folder in ("tkheur", "kernels", "train", "eval"):
        for path in sorted((REPO / folder).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            sources[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path.read_text()
    assert import_cycles(module_imports(sources)) == []


def test_the_cycle_check_finds_a_loop_through_a_local_import():
    sources = {
        "a": "import b\n",
        "b": "def f():\n    from c import g\n",
        "c": "from a import x\n",
        "d": "import a\n",
        "p": "",
        "p.q": "from p import r\n",
        "p.r": "from p import q\n",
    }
    assert import_cycles(module_imports(sources)) == [["a", "b", "c"], ["p.q", "p.r"]]
