"""The package is typed (py.typed) and its protocols work as static types in other projects."""

from __future__ import annotations

from pathlib import Path

import pytest

TYPING = Path(__file__).resolve().parent / "typing"


def test_py_typed_ships_with_the_package() -> None:
    import tactile_zoo

    assert (Path(tactile_zoo.__file__).parent / "py.typed").is_file()


@pytest.mark.slow
def test_protocols_check_user_encoders_statically(tmp_path: Path) -> None:
    # One mypy run (analysing torch dominates its cost): the conforming encoder passes, the one
    # without input_spec is rejected.
    api = pytest.importorskip("mypy.api", reason="mypy is in the test extra")
    files = [str(TYPING / "user_encoder.py"), str(TYPING / "bad_encoder.py")]
    out, err, status = api.run([*files, "--cache-dir", str(tmp_path), "--ignore-missing-imports"])
    report = out + err
    assert status == 1, report
    errors = [line for line in report.splitlines() if ": error:" in line]
    assert errors and all(line.split(":")[0].endswith("bad_encoder.py") for line in errors), report
    assert any("input_spec" in line for line in report.splitlines()), report
