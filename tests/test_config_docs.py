"""Every field of every configuration class is documented in its class docstring (issue 14).

A configuration is any ``*Config`` class of the package (equinox modules and dataclasses),
found by walking the package, so a new one is checked without being listed here. A field is
documented when the docstring's ``Attributes:`` (or ``Args:``) section has an entry for it,
alone or in a comma-separated group (``min_stance_s, min_swing_s: ...``).
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
import re

import pytest

import jaxmocap

_OPTIONAL = ("jaxmocap.sim", "jaxmocap.io.serial")  # need MuJoCo / pyserial


def _config_classes() -> list[type]:
    found: dict[str, type] = {}
    for info in pkgutil.walk_packages(jaxmocap.__path__, "jaxmocap."):
        if info.name.startswith(_OPTIONAL + ("jaxmocap.docs", "jaxmocap.__main__")):
            continue
        module = importlib.import_module(info.name)
        for name, obj in vars(module).items():
            if (
                inspect.isclass(obj)
                and name.endswith("Config")
                and obj.__module__ == info.name
                and dataclasses.is_dataclass(obj)
            ):
                found[f"{obj.__module__}.{name}"] = obj
    return [found[k] for k in sorted(found)]


CONFIGS = _config_classes()


def documented_fields(doc: str) -> set[str]:
    """Names with an entry in the docstring's Attributes/Args section."""
    names: set[str] = set()
    section = False
    for line in doc.splitlines():
        if re.match(r"^(Attributes|Args|Arguments|Fields):\s*$", line):
            section = True
            continue
        if section and re.match(r"^\S", line):  # the next section or prose
            section = bool(re.match(r"^(Attributes|Args|Arguments|Fields):\s*$", line))
            continue
        m = (
            re.match(r"^\s{2,8}([A-Za-z_][\w, ]*?)\s*(\([^)]*\))?:(\s|$)", line)
            if section
            else None
        )
        if m:
            names.update(n.strip() for n in m.group(1).split(",") if n.strip())
    return names


def test_the_walk_finds_the_configs():
    names = {c.__name__ for c in CONFIGS}
    for expected in ("ProcessConfig", "VqfConfig", "ZuptConfig", "ShoeConfig", "SmootherConfig"):
        assert expected in names, sorted(names)


def test_documented_fields_reads_groups_and_stops_at_the_next_section():
    doc = (
        "Title.\n\nAttributes:\n    a: one.\n    b, c: two\n        more.\n\nExample:\n    d: no\n"
    )
    assert documented_fields(doc) == {"a", "b", "c"}


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: c.__name__)
def test_every_config_field_is_documented(config):
    fields = [f.name for f in dataclasses.fields(config) if not f.name.startswith("_")]
    missing = [f for f in fields if f not in documented_fields(inspect.getdoc(config) or "")]
    assert not missing, (
        f"{config.__module__}.{config.__name__}: fields without an entry under 'Attributes:' "
        f"in the class docstring: {missing}"
    )
