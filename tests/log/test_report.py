"""``report.html``: self-contained, and checked in a real headless Chromium."""

from __future__ import annotations

import contextlib
import json
import os
import re
import select
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from qr01.log.mcap_log import McapRecorder
from qr01.log.report import FIGURES, REPORT_NAME, render_html, write_report
from qr01.log.run_folder import write_run
from qr01.sim.render import VideoRecorder
from qr01.sim.run import run_mission
from qr01.world import Plane, Scenario

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "chrome")
#: run in the page: wait for the load event, decode every image, load the video's metadata
CHECK_JS = """
new Promise(r => document.readyState === 'complete' ? r() : addEventListener('load', r))
.then(async () => {
  const out = {};
  const imgs = [...document.images];
  out.decoded = await Promise.all(imgs.map(i => i.decode().then(() => true, () => false)));
  out.images = imgs.map(i => ({alt: i.alt, w: i.naturalWidth, h: i.naturalHeight,
                               inline: i.src.startsWith('data:')}));
  const v = document.querySelector('video');
  if (v) {
    if (v.readyState < 1) await new Promise(r => {
      v.onloadedmetadata = r; v.onerror = r; setTimeout(r, 20000); });
    out.video = {ready: v.readyState, w: v.videoWidth, h: v.videoHeight, duration: v.duration,
                 error: v.error && v.error.code};
  }
  out.rows = document.querySelectorAll('#landings tbody tr').length;
  out.cells = [...document.querySelectorAll('#landings tbody td')].map(td => td.textContent);
  return out;
})
"""
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--hide-scrollbars",
)


class DevTools:
    """Headless Chromium driven over ``--remote-debugging-pipe`` (the DevTools protocol).

    Chromium reads commands from fd 3 and writes answers to fd 4, as NUL-terminated JSON.
    Unlike ``--dump-dom``, ``Runtime.evaluate`` with ``awaitPromise`` waits for the page's
    own asynchronous checks (image decoding, video metadata) to finish.
    """

    def __init__(self, exe: str, profile: Path):
        cmd_r, self._cmd_w = os.pipe()
        self._ans_r, ans_w = os.pipe()

        def child() -> None:  # dup first: the pipe ends may already be fds 3 and 4
            a, b = os.dup(cmd_r), os.dup(ans_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(
            [exe, *FLAGS, f"--user-data-dir={profile}", "--remote-debugging-pipe", "about:blank"],
            preexec_fn=child,
            close_fds=False,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(cmd_r)
        os.close(ans_w)
        self._id, self._buf = 0, b""
        pages = [t for t in self.call("Target.getTargets")["targetInfos"] if t["type"] == "page"]
        attach = {"targetId": pages[0]["targetId"], "flatten": True}
        self.session = self.call("Target.attachToTarget", attach)["sessionId"]

    def call(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._cmd_w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + 90.0
        while True:
            while b"\0" not in self._buf:
                ready, _, _ = select.select(
                    [self._ans_r], [], [], max(0.0, deadline - time.monotonic())
                )
                if not ready:
                    raise TimeoutError(f"no answer from Chromium to {method}")
                chunk = os.read(self._ans_r, 1 << 20)
                if not chunk:
                    raise RuntimeError("Chromium closed the DevTools pipe")
                self._buf += chunk
            raw, self._buf = self._buf.split(b"\0", 1)
            answer = json.loads(raw)
            if answer.get("id") == self._id:
                if "error" in answer:
                    raise RuntimeError(f"{method}: {answer['error']}")
                return answer["result"]

    def evaluate_on(self, url: str, expression: str):
        self.call("Page.navigate", {"url": url}, self.session)
        params = {"expression": expression, "awaitPromise": True, "returnByValue": True}
        result = self.call("Runtime.evaluate", params, self.session)
        assert "exceptionDetails" not in result, result
        return result["result"]["value"]

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.call("Browser.close")
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        os.close(self._cmd_w)
        os.close(self._ans_r)


def _browser() -> str:
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    if os.environ.get("CI"):
        pytest.fail("no Chromium: scripts/system-deps.sh installs Debian's chromium")
    pytest.skip("no Chromium installed (Debian: apt-get install chromium)")


def _chromium(args: list[str], profile: Path) -> subprocess.CompletedProcess:
    cmd = [_browser(), *FLAGS, f"--user-data-dir={profile}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=90, check=True)


@pytest.fixture(scope="module")
def run_folder(cfg, tmp_path_factory):
    """A run folder as ``qr01 simulate --video`` leaves it (video at 1 fps to keep it quick)."""
    out = tmp_path_factory.mktemp("run")
    sc = Scenario(planes=(Plane(18.0, 120.0, (3.0, 0.0, 0.4)),), seed=1)
    observers = [McapRecorder(cfg, out / "run.mcap"), VideoRecorder(cfg, out, fps=1.0)]
    result = run_mission(cfg, sc, "kinematic", observers=observers)
    files = write_run(result, out)
    assert out / REPORT_NAME in files
    return out, result


def test_report_is_self_contained(run_folder):
    out, _ = run_folder
    page = (out / REPORT_NAME).read_text()
    srcs = re.findall(r'\ssrc="([^"]*)"', page)
    assert len(srcs) >= len(FIGURES) + 4 + 1  # figures, snapshots, video
    assert all(s.startswith("data:") for s in srcs)
    assert "http://" not in page and "https://" not in page
    assert '<table id="landings">' in page and '<table id="topics">' in page


def test_report_in_headless_chromium(run_folder, tmp_path):
    out, result = run_folder
    browser = DevTools(_browser(), tmp_path)
    try:
        info = browser.evaluate_on((out / REPORT_NAME).as_uri(), CHECK_JS)
    finally:
        browser.close()
    assert all(info["decoded"]), info
    alts = [i["alt"] for i in info["images"]]
    assert sum(a.startswith("plane 1:") for a in alts) == 4  # the phase snapshots
    assert all(any(caption == a for a in alts) for _, caption in FIGURES)
    assert all(i["inline"] and i["w"] > 100 and i["h"] > 100 for i in info["images"]), info
    assert info["rows"] == len(result.landings) == 1
    assert "yes" in info["cells"] and "18.0" in info["cells"]
    if (out / "landing.mp4").exists():
        v = info["video"]
        assert v["error"] is None and v["ready"] >= 1 and (v["w"], v["h"]) == (640, 360)
        assert abs(v["duration"] - result.sim_time_s) < 2.0


def test_report_screenshot(run_folder, tmp_path):
    out, _ = run_folder
    shot = tmp_path / "report.png"
    _chromium(
        ["--window-size=1200,1600", f"--screenshot={shot}", (out / REPORT_NAME).as_uri()],
        tmp_path / "profile",
    )
    img = np.asarray(Image.open(shot).convert("RGB")).astype(float)
    assert img.shape[:2] == (1600, 1200)
    assert img.mean(axis=2).std() > 20  # text, tables and pictures, not a blank page


class _Result:
    def __init__(self, summary):
        self._s = summary

    def summary(self):
        return self._s


def test_report_without_video_and_escaped(tmp_path):
    summary = {
        "landings": [
            {
                "slope_deg": 35.0,
                "aspect_deg": 10.0,
                "est_slope_deg": None,
                "est_aspect_deg": None,
                "attempted": False,
                "landed": False,
                "failure": "refused: <slope> too steep & more",
                "pads_in_contact": [False, False],
                "tilt_at_rest_deg": None,
                "touchdown_speed_mps": None,
                "slide_m": None,
                "descent_time_s": None,
                "correctly_refused": True,
            }
        ],
        "success": True,
        "gear": "linkage",
        "seed": 3,
        "sim_time_s": 10.0,
        "wall_time_s": 1.0,
        "real_time_factor": 10.0,
        "time_split_s": {"physics": 0.5},
        "interrupted": False,
    }
    path = write_report(tmp_path, _Result(summary))
    page = path.read_text()
    assert "refused: &lt;slope&gt; too steep &amp; more" in page
    assert "refused (right)" in page and "qr01 simulate --video" in page
    assert "<video" not in page and not (tmp_path / "report.html.part").exists()
    assert render_html(tmp_path, summary).startswith("<!DOCTYPE html>")
