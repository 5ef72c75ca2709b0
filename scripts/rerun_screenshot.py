"""A picture of a recorded mission in Rerun's own viewer (the native one, from PyPI's
rerun-sdk, under Xvfb with Mesa's software renderer): the 3D view of the scene, the
drones, their plans and what they flew, beside the round figures and the event log.
How README.md's picture was made; not part of CI (a person checks the picture by eye).

    python scripts/rerun_screenshot.py MISSION.rrd OUT.png [--eye X,Y,Z] [--target X,Y,Z]

Needs Xvfb, xdotool and Mesa (Debian: xvfb xdotool libgl1-mesa-dri mesa-vulkan-drivers).
"""

import argparse
import os
import subprocess
import tempfile
import time
from pathlib import Path

import rerun.blueprint as rrb
from PIL import Image
from rerun.blueprint.archetypes import EyeControls3D


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("rrd")
    ap.add_argument("out")
    ap.add_argument("--eye", default="-215,-255,175", help="camera position, site metres")
    ap.add_argument("--target", default="0,0,30", help="what the camera looks at, site metres")
    ap.add_argument("--width", type=int, default=1600, help="width of the written PNG (px)")
    a = ap.parse_args()
    eye = [float(x) for x in a.eye.split(",")]
    target = [float(x) for x in a.target.split(",")]
    blueprint = rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="mission (site metres, ENU)",
                              eye_controls=EyeControls3D(position=eye, look_target=target, eye_up=[0, 0, 1])),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="metrics", name="rounds"),
                rrb.TextLogView(origin="events", name="events"),
            ),
            column_shares=[1, 1],
        ),
        # The latest time in the recording: a recording cut mid-mission shows it in flight.
        rrb.TimePanel(timeline="mission", state="collapsed", play_state="following"),
        collapse_panels=True,
    )
    with tempfile.TemporaryDirectory() as tmp:
        rbl = Path(tmp) / "view.rbl"
        raw = Path(tmp) / "raw.png"
        blueprint.save("ntm", rbl)
        # A screen larger than the window, its pointer in a corner the window does not
        # cover: the picture shows no hover tooltip. The viewer exits with an error after
        # writing it (winit under Xvfb).
        display = ":47"
        xvfb = subprocess.Popen(["Xvfb", display, "-screen", "0", "3400x2200x24"], stderr=subprocess.DEVNULL)
        try:
            env = {**os.environ, "DISPLAY": display}
            for _ in range(100):
                if subprocess.run(["xdotool", "mousemove", "3399", "2199"], env=env,
                                  stderr=subprocess.DEVNULL).returncode == 0:
                    break
                time.sleep(0.1)
            subprocess.run(["rerun", a.rrd, str(rbl), "--screenshot-to", str(raw), "--window-size", "1600x1000"],
                           env=env, timeout=300)
        finally:
            xvfb.terminate()
        image = Image.open(raw)
        height = round(image.height * a.width / image.width)
        image.convert("RGB").resize((a.width, height), Image.LANCZOS).save(a.out, optimize=True)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
