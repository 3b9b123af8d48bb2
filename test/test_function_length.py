"""No function of the package over about 60 lines of code (issue 12), unless its
docstring says why ("Long on purpose: ..."), and the long ones left from before only
shrink.

Code lines: the lines of the body after the docstring that are neither blank nor only a
comment.  ``KNOWN_LONG`` is the list of the functions that were longer when the rule came
in, each with the length it may not exceed; splitting one lowers or removes its entry.
"""

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "src" / "r2r_control" / "r2r_control"
LIMIT = 60
REASON = "Long on purpose:"

#: function (path in the package : qualified name) -> code lines it may not exceed
KNOWN_LONG = {
    "sweep.py:main": 109,
    "ros/replay_node.py:Plan.__init__": 99,
    "compare.py:main": 97,
    "report.py:_write_figures": 93,
    "ros/node_runtime.py:run_node": 66,
    "launcher.py:_run_stack": 82,
    "ros/recorder_node.py:RecorderNode.__init__": 76,
    "sweep.py:write_plot": 72,
    "ros/recorder_node.py:RecorderNode._callback": 69,
    "ros/replay_node.py:replay": 68,
    "core/simulation.py:simulate": 65,
    "report.py:report": 64,
}


def code_lines(lines, node) -> int:
    """Non-blank, non-comment lines of ``node``'s body after its docstring."""
    body = node.body
    start = body[0].lineno
    if ast.get_docstring(node) is not None:
        start = body[0].end_lineno + 1
    return sum(1 for line in lines[start - 1:node.end_lineno]
               if line.strip() and not line.strip().startswith("#"))


def functions():
    """(key, code lines, docstring) of every function and method of the package."""
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        lines = text.splitlines()
        rel = path.relative_to(PACKAGE).as_posix()

        def walk(node, prefix):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    name = prefix + child.name
                    yield f"{rel}:{name}", code_lines(lines, child), ast.get_docstring(child)
                    yield from walk(child, name + ".")
                elif isinstance(child, ast.ClassDef):
                    yield from walk(child, prefix + child.name + ".")

        yield from walk(ast.parse(text), "")


def test_code_lines_counts_what_it_says():
    src = 'def f():\n    """Doc.\n\n    More."""\n    a = 1\n\n    # note\n    return a\n'
    node = ast.parse(src).body[0]
    assert code_lines(src.splitlines(), node) == 2


def test_no_new_long_function():
    long = {key: (n, doc) for key, n, doc in functions() if n > LIMIT}
    unexplained = {key: n for key, (n, doc) in long.items()
                   if key not in KNOWN_LONG and REASON not in (doc or "")}
    assert not unexplained, (f"functions over {LIMIT} code lines (split them, or say why in "
                             f"the docstring with {REASON!r}): {unexplained}")


@pytest.mark.parametrize("key", sorted(KNOWN_LONG))
def test_known_long_functions_only_shrink(key):
    found = {k: n for k, n, _doc in functions()}
    assert key in found, f"{key} is gone or renamed: remove it from KNOWN_LONG"
    assert found[key] <= KNOWN_LONG[key], (key, found[key])
    if found[key] <= LIMIT:
        pytest.fail(f"{key} is {found[key]} lines now: remove it from KNOWN_LONG")
