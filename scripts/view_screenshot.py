"""Screenshot the live view during the main job, for the docs (docs/images/view.png).

Starts ``tendon-arm view`` on a free port and opens it in the browser the tests use
(test/browser.py: Debian's chromium, headless, software WebGL, viser's notices hidden);
once the page has drawn its first frame (the base's axes: on a loaded machine software
WebGL takes minutes to it, longer than the demo runs), it runs the README's main command
``scripts/main.sh`` (the full demo, or ``--quick``; figure and node logs in ``out/`` as
usual) in the same ROS domain, which the view follows over DDS, and screenshots the page
every few seconds while the demo executes its paths.  It keeps the last screenshot taken
during the helix with the backbone drawn (failing that, during the line), writes it to
``--output`` and says when it was taken; on a machine too loaded for any screenshot to
come back while a path runs, it takes one of the page as the demo left it (the last
state the view heard: the trail of the helix, the status) and says so.  The view draws
``--rate`` (3) times a second, so that the software renderer keeps up and answers
screenshots while the arm moves.
Exit status: the demo's (the screenshot is written either way, with the demo's
account printed), 1 if no screenshot of the arm was taken while it moved.

    .venv/bin/python scripts/view_screenshot.py [--quick] [--output docs/images/view.png]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "test"))

from browser import NOTICES, Browser, colour_mask, find_chromium, orange_mask  # noqa: E402

from tendon_arm_ros.apps.view import view_beside  # noqa: E402

SCENE_COLUMNS = slice(0, 640)  # as test_view.py: the scene left of the control panel
MIN_ARM_PIXELS = 600


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="demo --quick (a shorter run)")
    p.add_argument("--output", type=Path, default=REPO / "docs" / "images" / "view.png")
    p.add_argument("--every", type=float, default=3.0, help="seconds between screenshots")
    p.add_argument("--rate", type=float, default=3.0,
                   help="the view's drawings per second (default %(default)s: a software "
                        "renderer on a loaded machine keeps up and answers screenshots)")
    args = p.parse_args(argv)
    if find_chromium() is None:
        print("view_screenshot: needs chromium (apt-get install chromium)", file=sys.stderr)
        return 1
    work = Path(tempfile.mkdtemp(prefix="view_screenshot_"))
    env = dict(os.environ, ROS_DOMAIN_ID=str(1 + os.getpid() % 100),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    cmd = ["bash", str(REPO / "scripts" / "main.sh")] + (["--quick"] if args.quick else [])
    lines: list[str] = []
    out: list[str] = []
    best: dict[str, tuple[bytes, str]] = {}  # job -> (png, when)
    t0 = time.monotonic()
    with contextlib.ExitStack() as stack:
        url = stack.enter_context(view_beside(port=0, env=env, log=print,
                                               rate=args.rate))
        browser = Browser(work / "chromium-profile")
        stack.callback(browser.close)
        browser.open(url, hidden=NOTICES)
        while True:  # the page's first frame: the base's red x axis
            image, _png = browser.screenshot(timeout=900.0)
            if int(colour_mask(image[:, SCENE_COLUMNS], (230, 30, 30), 60).sum()) >= 30:
                break
            if time.monotonic() - t0 > 900.0:
                print("view_screenshot: the page drew nothing in 900 s", file=sys.stderr)
                return 1
            time.sleep(1.0)
        print(f"view_screenshot: the page's first frame after {time.monotonic() - t0:.0f} s;"
              " starting the demo", flush=True)
        demo = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        readers = [threading.Thread(target=lambda s=s, b=b: b.extend(s), daemon=True)
                   for s, b in ((demo.stderr, lines), (demo.stdout, out))]
        for r in readers:
            r.start()
        while demo.poll() is None:
            image, png = browser.screenshot(timeout=600.0)
            if any("stopped " in ln for ln in lines):
                break  # the stack is gone: the page shows what it last heard
            # the job under way: the last "<job>: executing" / "<job>: planning" line
            stages = [m for m in (re.search(r"demo: ([\w ]+): (executing|planning)", ln)
                                  for ln in list(lines)) if m]
            job = stages[-1].group(1) if stages and stages[-1].group(2) == "executing" \
                else None
            drawn = int(orange_mask(image[:, SCENE_COLUMNS]).sum())
            when = f"{time.monotonic() - t0:.0f} s, {lines[-1].strip() if lines else '-'}"
            print(f"view_screenshot: {when}: backbone {drawn} px", flush=True)
            if job is not None and drawn >= MIN_ARM_PIXELS:
                best[job] = (png, when)
            time.sleep(args.every)
        code = demo.wait()
        for r in readers:
            r.join(timeout=5)
        if not best:  # none came while a path ran: the page as the demo left it
            image, png = browser.screenshot(timeout=900.0)
            if int(orange_mask(image[:, SCENE_COLUMNS]).sum()) >= MIN_ARM_PIXELS:
                best["the end"] = (png, f"{time.monotonic() - t0:.0f} s, after the demo: "
                                   "the last state the view heard")
    print("".join(lines)[-2000:] + "".join(out)[-1500:], end="")  # the demo's account
    chosen = best.get("helix") or best.get("line") or best.get("the end")
    if chosen is None:
        print("view_screenshot: no screenshot of the arm drawn while the demo executed",
              file=sys.stderr)
        return 1
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_bytes(chosen[0])
    print(f"view_screenshot: wrote {args.output} (taken at {chosen[1]})")
    if code != 0:  # the picture is still the view during the demo: say how the demo ended
        print(f"view_screenshot: the demo exited {code} (its criteria above)",
              file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
