"""The committed generated files match the parameter tables they are generated from."""

import os

from r2r_control.core import parameters as P

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _read(rel):
    with open(os.path.join(ROOT, rel), encoding="utf-8") as fh:
        return fh.read()


def test_template_yaml_is_up_to_date():
    assert _read("config/template.yaml") == P.template_yaml(), (
        "config/template.yaml is stale: run python -m r2r_control.compare "
        "--write-template config/template.yaml")


def test_parameter_docs_are_up_to_date():
    assert _read("docs/parameters.md") == P.parameters_markdown(), (
        "docs/parameters.md is stale: run python -m r2r_control.compare "
        "--write-parameter-docs docs/parameters.md")


def test_template_declares_every_parameter_at_its_default():
    flat = P.parse_parameter_yaml(_read("config/template.yaml"), source="template.yaml")
    assert set(flat) == set(P.SPECS)
    assert P.validate({**P.defaults(), **flat}) == P.validate(P.defaults())
