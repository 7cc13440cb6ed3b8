"""Is a screw thread stable in MuJoCo, and what would touch see when the nut is tight?

A standalone probe for issue 22's screwing task (no tactile_zoo scene): a nut on a thread, a
hinge about z coupled to a slide along z by an equality constraint (``lead`` per turn), seated
after ``turns`` turns by a limit on the hinge. Two pads squeeze it through position servos,
and a wrist hinge turns the pads at a fixed rate. At the scene's timestep (1/510 s) and
contact settings (elliptic cones, impratio 10) it logs the nut's angle, its feed, the slip
(wrist angle less nut angle) and the pads' tangential contact force, and reports where the nut
seated and how the grip behaved after.

Two settings decide whether it holds, both in the constraint's own units: the coupling must
be written as the hinge following the slide (``spin = -feed / lead``, a residual in radians),
and the seat must be a limit on the hinge. Written the other way round, a residual in metres
of 0.13 mm per radian is too small for the solver, and the nut spins on past its seat.

Usage::

    python benchmarks/sim_screw_probe.py --turns 0.75 1.5 3 --out benchmarks/results/sim_screw_probe.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from tactile_zoo.sim.scene import TIMESTEP  # the scene's (30 Hz control, 17 substeps)


def model_xml(turns: float, lead: float) -> str:
    per_rad = lead / (2 * math.pi)
    return f"""
<mujoco>
  <compiler angle="radian"/>
  <option timestep="{TIMESTEP}" cone="elliptic" impratio="10"/>
  <worldbody>
    <body name="nut" pos="0 0 0.05">
      <joint name="spin" type="hinge" axis="0 0 1" damping="0.002" limited="true"
             range="0 {turns * 2 * math.pi}" solreflimit="0.005 1"/>
      <joint name="feed" type="slide" axis="0 0 1" damping="0.5"/>
      <geom type="cylinder" size="0.008 0.004" mass="0.01" friction="1 0.01 0.001"/>
    </body>
    <body name="wrist" pos="0 0 0.05">
      <joint name="turn" type="hinge" axis="0 0 1" damping="0.1"/>
      <geom type="sphere" size="0.002" pos="0 0 0.02" mass="0.05" contype="0" conaffinity="0"/>
      <body name="left">
        <joint name="lx" type="slide" axis="1 0 0" damping="5"/>
        <geom type="box" size="0.002 0.006 0.004" pos="-0.0105 0 0" mass="0.02"
              friction="1 0.01 0.001"/>
      </body>
      <body name="right">
        <joint name="rx" type="slide" axis="1 0 0" damping="5"/>
        <geom type="box" size="0.002 0.006 0.004" pos="0.0105 0 0" mass="0.02"
              friction="1 0.01 0.001"/>
      </body>
    </body>
  </worldbody>
  <equality>
    <joint joint1="spin" joint2="feed" polycoef="0 {-1 / per_rad} 0 0 0" solref="0.005 1"/>
  </equality>
  <actuator>
    <position joint="turn" kp="2" kv="0.05"/>
    <position joint="lx" kp="3000"/>
    <position joint="rx" kp="3000"/>
  </actuator>
</mujoco>"""


def probe(turns: float, lead: float, rate: float, seconds: float) -> dict[str, Any]:
    import mujoco
    import numpy as np

    m = mujoco.MjModel.from_xml_string(model_xml(turns, lead))
    d = mujoco.MjData(m)
    spin, feed, turn = (int(m.joint(n).qposadr[0]) for n in ("spin", "feed", "turn"))
    seat = turns * 2 * math.pi
    log, force = [], np.zeros(6)
    seated_at = None
    for step in range(int(seconds / TIMESTEP)):
        t = step * TIMESTEP
        d.ctrl[:] = [rate * t, 0.0012, -0.0012]  # the pads squeeze through 1.2 mm each
        mujoco.mj_step(m, d)
        if not np.isfinite(d.qpos).all():
            return {"turns": turns, "diverged_at_s": round(t, 3)}
        tangential = 0.0
        for i in range(d.ncon):
            mujoco.mj_contactForce(m, d, i, force)
            tangential += float(np.hypot(force[1], force[2]))
        if seated_at is None and d.qpos[spin] >= seat - 0.01:
            seated_at = t
        log.append((t, float(d.qpos[turn]), float(d.qpos[spin]), float(d.qpos[feed]), tangential))
    arr = np.array(log)
    before = arr[(arr[:, 0] > 0.3) & (arr[:, 2] < seat - 0.2)]
    after = arr[arr[:, 0] > (seated_at or seconds) + 0.3]
    coupling = before[:, 3] + before[:, 2] * lead / (2 * math.pi)
    return {
        "turns": turns,
        "lead_mm": lead * 1e3,
        "seated_at_s": None if seated_at is None else round(seated_at, 3),
        "nut_angle_max_rad": round(float(arr[:, 2].max()), 3),
        "seat_rad": round(seat, 3),
        "past_seat_rad": round(float(arr[:, 2].max() - seat), 3),
        "feed_final_mm": round(float(arr[-1, 3]) * 1e3, 3),
        "coupling_error_max_mm": round(float(np.abs(coupling).max()) * 1e3, 4),
        "slip_while_turning_rad": [
            round(float((before[:, 1] - before[:, 2]).min()), 3),
            round(float((before[:, 1] - before[:, 2]).max()), 3),
        ],
        "tangential_while_turning_N": round(float(before[:, 4].mean()), 2),
        "slip_rate_when_tight_rad_s": (
            round(float(np.polyfit(after[:, 0], after[:, 1] - after[:, 2], 1)[0]), 3)
            if len(after) > 10
            else None
        ),
        "tangential_when_tight_N": round(float(after[:, 4].mean()), 2) if len(after) else None,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--turns", type=float, nargs="+", default=[0.75, 1.5, 3.0])
    parser.add_argument("--lead", type=float, default=0.0008, help="thread lead (m per turn)")
    parser.add_argument("--rate", type=float, default=2.0, help="wrist speed (rad/s)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    rows = []
    for turns in args.turns:
        seconds = turns * 2 * math.pi / args.rate + 2.0
        rows.append(probe(turns, args.lead, args.rate, seconds))
        sys.stdout.write(json.dumps(rows[-1]) + "\n")
    if args.out is not None:
        args.out.write_text(json.dumps({"rate_rad_s": args.rate, "runs": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
