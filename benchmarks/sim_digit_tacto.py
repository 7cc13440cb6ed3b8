"""TACTO as a reference for the simulated DIGIT: the same contact depths rendered by both.

A test-time reference only, never a runtime dependency. TACTO (facebookresearch/tacto, MIT)
runs in a venv of its own (tacto 0.0.3 needs three overrides, ``shared/SIM_NOTES.md``)::

    python3 -m venv /tmp/tacto-venv && /tmp/tacto-venv/bin/pip install tacto==0.0.3 && \\
        /tmp/tacto-venv/bin/pip install networkx==3.4.2 PyOpenGL==3.1.10
    PYTHONPATH=src python benchmarks/sim_digit_tacto.py --tacto-python /tmp/tacto-venv/bin/python \\
        --out benchmarks/results/sim_digit_tacto.json --figure docs/assets/sim_digit_tacto.png

This process computes the depths (:mod:`benchmarks.sim_digit_response`'s contacts, the gel
model's indentation) and renders them with :class:`~tactile_zoo.sim.digit.DigitShader`; a
child process in the TACTO venv renders the same depths with ``Renderer.render_from_depth``
(no noise, its own no-contact render as the background, the bundled real background). Both
are measured with the same statistics.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from tactile_zoo.sim.digit import DigitShader
from tactile_zoo.sim.gel import GelModel

sys.path.insert(0, str(Path(__file__).parent))
from sim_digit_response import contacts, statistics  # noqa: E402

#: What the child runs in the TACTO venv: depths.npz in, frames.npz out.
_CHILD = r"""
import os, sys, time
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
import numpy as np
np.float = float; np.int = int  # tacto 0.0.3 uses the removed aliases
import tacto
from tactile_zoo_assets_bg import BG
depths = np.load(sys.argv[1])
r = tacto.Renderer(width=240, height=320, background=BG, config_path=tacto.get_digit_config_path())
out = {"blank": r.render_from_depth(np.zeros((32, 24)), noise=False)[0]}
start = time.perf_counter()
for k in depths.files:
    out[k] = r.render_from_depth(depths[k].astype(np.float64), noise=False)[0]
out["ms_per_frame"] = np.array((time.perf_counter() - start) / len(depths.files) * 1e3)
np.savez(sys.argv[2], **out)
"""

#: Shown side by side: (case, force).
SHOWN = [
    ("TouchSqueeze", 5.5),
    ("TouchSqueeze", 9.0),
    ("PressHold", 6.0),
    ("PressHold", 8.0),
    ("sphere, 4 mm (shape reference)", 1.0),
    ("sphere, 4 mm (shape reference)", 4.0),
]


def _tacto_statistics(frame: np.ndarray, blank: np.ndarray) -> dict[str, float]:
    change = np.abs(frame.astype(np.float32) - blank.astype(np.float32))
    top = change.max(axis=2).ravel()
    n = top.size // 100
    grey = change.mean(axis=2)
    return {
        "peak": round(float(np.partition(top, -n)[-n:].mean()), 2),
        "mean": round(float(change.mean()), 2),
        "extent": round(float((cv2.GaussianBlur(grey, (0, 0), 2) > 8).mean()), 4),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tacto-python", required=True, help="python of the TACTO venv")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--figure", type=Path, default=None)
    args = parser.parse_args()
    from tactile_zoo.assets import load_digit_frame

    cases = contacts(GelModel())
    depths = {f"{name}|{f:g}": fn(f) for name, (fn, forces, _) in cases.items() for f in forces}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        np.savez(root / "depths.npz", **depths)
        # The real no-contact frame TACTO adds its change to, as the DigitShader does.
        np.save(root / "bg.npy", load_digit_frame())
        (root / "tactile_zoo_assets_bg.py").write_text(
            f"import numpy as np\nBG = np.load({str(root / 'bg.npy')!r})\n"
        )
        (root / "child.py").write_text(_CHILD)
        subprocess.run(
            [
                args.tacto_python,
                str(root / "child.py"),
                str(root / "depths.npz"),
                str(root / "t.npz"),
            ],
            check=True,
            cwd=root,
        )
        tacto = dict(np.load(root / "t.npz"))
    shader = DigitShader()
    result: dict[str, object] = {"tacto_ms_per_frame": round(float(tacto.pop("ms_per_frame")), 1)}
    blank = tacto.pop("blank")
    for key, depth in depths.items():
        result[key] = {
            "ours": statistics(shader, depth),
            "tacto": _tacto_statistics(tacto[key], blank),
        }
    text = json.dumps(result, indent=1)
    sys.stdout.write(text + "\n")
    if args.out:
        args.out.write_text(text + "\n")
    if args.figure:
        tiles = []
        for name, f in SHOWN:
            key = f"{name}|{f:g}"
            shader.reseed(0)
            ours = shader.render(depths[key])
            pair = []
            for img, who in ((ours, "ours"), (tacto[key], "TACTO")):
                small = cv2.resize(np.ascontiguousarray(img), (90, 120))
                label = f"{who} {name.split(',')[0][:5]} {f:g}N"
                cv2.putText(
                    small, label, (2, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (255, 255, 255), 1
                )
                pair.append(small)
            tiles.append(np.concatenate(pair, axis=0))
        cv2.imwrite(
            str(args.figure), np.concatenate(tiles, axis=1), [cv2.IMWRITE_PNG_COMPRESSION, 9]
        )


if __name__ == "__main__":
    main()
