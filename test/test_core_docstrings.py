"""The core's public API is documented (issue 12; python-control checks its own with
numpydoc): every public class, function and method defined in ``r2r_control.core`` has
a docstring (inherited from its Protocol for the implementations of ``Observer.update``
and ``Controller.compute``), and a numpydoc section header in one is underlined to its
length.  A second test shows the check finds a missing docstring and a bad underline."""

import importlib
import inspect
import pkgutil
import re
import types

import r2r_control.core as core

SECTION = re.compile(r"^\s*(Parameters|Returns|Raises|Yields|Attributes|Notes|Examples)\s*$")


def _public_objects(module):
    for name, obj in vars(module).items():
        if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
            continue
        if inspect.isfunction(obj):
            yield f"{module.__name__}.{name}", obj
        elif inspect.isclass(obj):
            yield f"{module.__name__}.{name}", obj
            for attr, member in vars(obj).items():
                if not attr.startswith("_") and inspect.isfunction(member):
                    yield f"{module.__name__}.{name}.{attr}", getattr(obj, attr)


def _problems(module):
    out = []
    for where, obj in _public_objects(module):
        doc = inspect.getdoc(obj)
        if not doc or not doc.strip():
            out.append(f"{where}: no docstring")
            continue
        lines = doc.splitlines()
        for i, line in enumerate(lines):
            if SECTION.match(line):
                under = lines[i + 1].strip() if i + 1 < len(lines) else ""
                if under != "-" * len(line.strip()):
                    out.append(f"{where}: section {line.strip()!r} not underlined to its length")
    return out


def test_core_public_api_is_documented():
    modules = [importlib.import_module(f"{core.__name__}.{m.name}")
               for m in pkgutil.iter_modules(core.__path__)]
    assert len(modules) >= 10
    problems = [p for module in modules for p in _problems(module)]
    assert not problems, "\n".join(problems)


def test_the_check_finds_what_it_should():
    bad = types.ModuleType("r2r_fake")
    exec("def undocumented(x):\n    return x\n\n"
         "def badly(x):\n    '''Summary.\n\n    Parameters\n    ---\n    x : int\n    '''\n",
         bad.__dict__)
    for f in ("undocumented", "badly"):
        bad.__dict__[f].__module__ = "r2r_fake"
    assert _problems(bad) == ["r2r_fake.undocumented: no docstring",
                              "r2r_fake.badly: section 'Parameters' not underlined to its length"]
