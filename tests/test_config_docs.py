"""docs/configuration.md is generated from the config dataclasses and must stay in step with them."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
import types
from pathlib import Path
from types import ModuleType

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "gen_config_reference.py"


@pytest.fixture(scope="module")
def gen() -> ModuleType:
    # docs/ is no package: load the script by path, as `python docs/gen_config_reference.py` does.
    spec = importlib.util.spec_from_file_location("gen_config_reference", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_listed_field_has_a_description(gen: ModuleType) -> None:
    missing = gen.missing_descriptions(gen.CONFIG_CLASSES)
    assert not missing, (
        "config fields without an 'Attributes:' entry in their class docstring: "
        + ", ".join(missing)
    )


def test_reference_is_up_to_date(gen: ModuleType) -> None:
    current = gen.OUTPUT.read_text(encoding="utf-8") if gen.OUTPUT.is_file() else None
    # Freshness only: missing descriptions are the test above's failure, marked in the page.
    assert current == gen.render(strict=False), (
        "docs/configuration.md is stale or missing: run python docs/gen_config_reference.py"
    )


# --------------------------------------------------------------------------- the generator itself


@dataclasses.dataclass
class _Documented:
    """A config for the generator's own test.

    Longer prose that is not part of the summary.

    Attributes:
        name: What it is called.
        shape: Its size, given as
            ``(H, W)`` pixels; long descriptions
            span lines.
        tags: Labels.

    Example:
        not an attribute: ignored.
    """

    name: str
    shape: tuple[int, int] | None = (2, 3)
    tags: list[str] = dataclasses.field(default_factory=lambda: ["a"])
    _cache: dict = dataclasses.field(default_factory=dict, init=False)


@dataclasses.dataclass
class _Undocumented:
    """Only one field described.

    Attributes:
        first: Described.
    """

    first: int = 0
    second: int = 1


@pytest.fixture()
def fake_module(monkeypatch: pytest.MonkeyPatch) -> str:
    module = types.ModuleType("_config_docs_fixture")
    module._Documented = _Documented
    module._Undocumented = _Undocumented
    module.not_a_dataclass = object
    monkeypatch.setitem(sys.modules, module.__name__, module)
    return module.__name__


def test_attributes_section_is_parsed_and_joined(gen: ModuleType) -> None:
    assert gen.attribute_descriptions(_Documented.__doc__) == {
        "name": "What it is called.",
        "shape": "Its size, given as ``(H, W)`` pixels; long descriptions span lines.",
        "tags": "Labels.",
    }


def test_table_rows_use_annotations_and_defaults(gen: ModuleType, fake_module: str) -> None:
    text = gen.render([f"{fake_module}:_Documented"])
    assert "| `name` | `str` | *required* | What it is called. |" in text
    # Pipes of a union would split the Markdown cell, so they are escaped.
    assert "| `shape` | `tuple[int, int] \\| None` | `(2, 3)` | Its size" in text
    assert "| `tags` | `list[str]` | `['a']` | Labels. |" in text
    assert "_cache" not in text  # init=False: internal state, not a setting
    assert "A config for the generator's own test." in text
    assert "Longer prose" not in text


def test_missing_description_names_class_and_field(gen: ModuleType, fake_module: str) -> None:
    spec = f"{fake_module}:_Undocumented"
    assert gen.missing_descriptions([spec]) == ["_Undocumented.second"]
    with pytest.raises(gen.ConfigDocError, match=r"_Undocumented\.second"):
        gen.render([spec])


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("no_colon", "expected 'module:Class'"),
        ("tactile_zoo_no_such_module:X", "cannot import"),
        ("{mod}:Missing", "has no Missing"),
        ("{mod}:not_a_dataclass", "not a dataclass"),
    ],
)
def test_bad_entries_are_errors(gen: ModuleType, fake_module: str, spec: str, message: str) -> None:
    with pytest.raises(gen.ConfigDocError, match=message):
        gen.load_class(spec.format(mod=fake_module))


def test_check_mode_reports_a_stale_file(
    gen: ModuleType, fake_module: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(gen, "CONFIG_CLASSES", (f"{fake_module}:_Documented",))
    out = tmp_path / "configuration.md"
    out.write_text("old\n", encoding="utf-8")
    assert gen.main(["--check", "--output", str(out)]) == 1
    assert gen.main(["--output", str(out)]) == 0
    assert gen.main(["--check", "--output", str(out)]) == 0
    monkeypatch.setattr(gen, "CONFIG_CLASSES", (f"{fake_module}:_Undocumented",))
    assert gen.main(["--output", str(out)]) == 1  # written, but undocumented fields fail
    assert "| `second` | `int` | `1` | **undocumented** |" in out.read_text(encoding="utf-8")
    assert gen.main(["--check", "--output", str(out)]) == 1
