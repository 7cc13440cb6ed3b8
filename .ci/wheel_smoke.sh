#!/usr/bin/env bash
# Builds the sdist and wheel, checks what the wheel carries, installs it (not editable) into a
# fresh venv and runs the CLI and a build/forward smoke test from outside the source tree.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
TORCH_PINS=${TORCH_PINS:-"torch==2.14.1 torchvision==0.29.1"}
rm -rf dist
.venv/bin/python -m build --sdist --wheel --outdir dist . >/dev/null
.venv/bin/python - <<'PY'
import sys, zipfile
from pathlib import Path
wheel = next(Path("dist").glob("*.whl"))
names = zipfile.ZipFile(wheel).namelist()
need = ["tactile_zoo/assets/tacto_bg_digit_240_320.jpg", "tactile_zoo/assets/TACTO_LICENSE",
        "tactile_zoo/py.typed", "tactile_zoo/constants.py"]
missing = [n for n in need if n not in names]
stray = [n for n in names if n.startswith("tests/") or "/tests/" in n]
if missing or stray:
    sys.exit(f"{wheel.name}: missing {missing}, files from tests/: {stray}")
print(f"{wheel.name}: {len(names)} files, assets and licence present, nothing from tests/")
PY
venv=$(mktemp -d)/venv
"$PYTHON" -m venv "$venv"
"$venv/bin/pip" install -q $TORCH_PINS
"$venv/bin/pip" install -q dist/*.whl
work=$(mktemp -d)
cp .ci/wheel_smoke.py "$work/"
(cd "$work" && "$venv/bin/tactile-zoo" list >/dev/null && "$venv/bin/python" wheel_smoke.py)
rm -rf "$(dirname "$venv")" "$work"
