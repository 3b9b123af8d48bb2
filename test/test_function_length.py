"""No function of the package over about 60 lines of code (issue 12), unless its
docstring says why ("Long on purpose: ...").

Code lines: the lines of the body after the docstring that are neither blank nor only a
comment (a nested function's lines count for the function around it too).
"""

import ast
import pathlib

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "src" / "r2r_control" / "r2r_control"
LIMIT = 60
REASON = "Long on purpose:"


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
    unexplained = {key: n for key, (n, doc) in long.items() if REASON not in (doc or "")}
    assert not unexplained, (f"functions over {LIMIT} code lines (split them, or say why in "
                             f"the docstring with {REASON!r}): {unexplained}")


def test_a_long_function_is_found_and_a_reason_excuses_it():
    body = "".join(f"    x{i} = {i}\n" for i in range(LIMIT + 1))
    for doc, excused in (("", False), ('    """Long on purpose: a table."""\n', True)):
        node = ast.parse(f"def f():\n{doc}{body}").body[0]
        n = code_lines(f"def f():\n{doc}{body}".splitlines(), node)
        assert n == LIMIT + 1
        assert (REASON in (ast.get_docstring(node) or "")) is excused
