"""The docs site's generated landing page is current (``mkdocs build --strict`` runs in make)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_landing_page_tables_match_the_registry(one_thread: None) -> None:
    spec = importlib.util.spec_from_file_location("gen_components", DOCS / "gen_components.py")
    assert spec is not None and spec.loader is not None
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert gen.main(["--check"]) == 0, "docs/index.md is stale: run python docs/gen_components.py"
    text = (DOCS / "index.md").read_text()
    import tactile_zoo as tz

    for name in tz.list_encoders() + tz.list_fusions():
        assert f"| `{name}` |" in text
