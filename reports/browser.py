"""A report page in headless Chromium: does every image and video it references load, and what
does it look like (a screenshot). Debian's ``chromium`` (``.ci/run`` installs it).

``check_page(page)`` loads a small probe page beside ``page`` that opens it in an iframe, waits
for each ``<img>`` (loaded with a non-zero natural width), each ``<video>`` (its first frame decoded:
``loadeddata``) and each video's poster image, and returns one entry per reference:
``{"kind", "src", "ok", ...}`` (videos add their decoded width, height and duration).
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from tasks.atomic import atomic_write

BROWSERS = ("chromium", "chromium-browser", "google-chrome")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--mute-audio",
         "--allow-file-access-from-files", "--no-first-run", "--disable-dev-shm-usage")

PROBE = """<!DOCTYPE html><html><body><pre id="result">pending</pre>
<iframe id="page" src="%(page)s" style="width:1400px;height:900px"></iframe>
<script>
function loads(img) {
  return new Promise(r => {
    if (img.complete) return r(img.naturalWidth > 0);
    img.addEventListener("load", () => r(img.naturalWidth > 0)); img.addEventListener("error", () => r(false));
  });
}
function decodes(v) {
  return new Promise(r => {
    if (v.readyState >= 2) return r(true);
    if (v.error) return r(false);
    v.addEventListener("loadeddata", () => r(true)); v.addEventListener("error", () => r(false));
    v.preload = "auto"; v.load();
  });
}
document.getElementById("page").addEventListener("load", async () => {
  const doc = document.getElementById("page").contentDocument;
  const res = [];
  for (const img of Array.from(doc.images))
    res.push({kind: "img", src: img.getAttribute("src"), ok: await loads(img)});
  for (const v of Array.from(doc.querySelectorAll("video"))) {
    const ok = await decodes(v);
    res.push({kind: "video", src: v.getAttribute("src"), ok: ok && v.videoWidth > 0,
              width: v.videoWidth, height: v.videoHeight, duration: v.duration});
    if (v.getAttribute("poster")) {
      const p = new Image(); p.src = v.poster;
      res.push({kind: "poster", src: v.getAttribute("poster"), ok: await loads(p)});
    }
  }
  document.getElementById("result").textContent = "RESULT" + JSON.stringify(res) + "END";
});
</script></body></html>
"""


class BrowserError(RuntimeError):
    pass


def find_browser() -> str | None:
    return next((p for p in map(shutil.which, BROWSERS) if p), None)


def _run(args: list[str], timeout_s: float) -> subprocess.CompletedProcess:
    exe = find_browser()
    if exe is None:
        raise BrowserError(f"no headless browser on PATH (one of {', '.join(BROWSERS)})")
    with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
        return subprocess.run([exe, *FLAGS, f"--user-data-dir={profile}", *args], capture_output=True, text=True,
                              errors="replace", timeout=timeout_s, stdin=subprocess.DEVNULL, check=False)


def check_page(page: Path | str, *, timeout_s: float = 120.0) -> list[dict]:
    """Every image, video and poster ``page`` references, loaded in headless Chromium (module doc)."""
    page = Path(page).resolve()
    # the probe page sits beside the page (same origin), written like every other file
    probe = atomic_write(page.parent / f".probe-{os.getpid()}-{page.stem}.html", PROBE % {"page": page.name})
    try:
        proc = _run(["--virtual-time-budget=60000", "--dump-dom", Path(probe).as_uri()], timeout_s)
    finally:
        os.remove(probe)
    m = re.search(r"RESULT(.*?)END", proc.stdout, re.S)
    if m is None:
        raise BrowserError(f"the probe page did not finish (exit {proc.returncode}): "
                           f"{(proc.stderr.strip().splitlines() or ['no output'])[-1][:300]}")
    return json.loads(m.group(1).replace("&amp;", "&").replace("&lt;", "<").replace("&gt;", ">").replace("&quot;", '"'))


def screenshot(page: Path | str, png: Path | str, *, width: int = 1400, height: int = 2400,
               timeout_s: float = 120.0) -> Path:
    """A ``width`` x ``height`` screenshot of ``page`` written to ``png``."""
    png = Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    proc = _run([f"--window-size={width},{height}", "--virtual-time-budget=20000", f"--screenshot={png}",
                 Path(page).resolve().as_uri()], timeout_s)
    if proc.returncode != 0 or not png.is_file():
        raise BrowserError(f"chromium wrote no screenshot (exit {proc.returncode}): "
                           f"{(proc.stderr.strip().splitlines() or ['no output'])[-1][:300]}")
    return png
