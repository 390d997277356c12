"""Drives a QC report page in headless Chromium (Playwright, Debian's
chromium, WebGL through SwiftShader) the way a reviewer would, and prints what
it saw as JSON for tests/it/artist_loop.rs to assert on.

usage: viewerref.py REPORT_DIR SHOTS_DIR
  REPORT_DIR: a `fdls report --out` folder (index.html, qc.json)
  SHOTS_DIR:  where to write the screenshots it compares
"""

import io
import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageChops, ImageDraw
from playwright.sync_api import sync_playwright

ARGS = [
    "--no-sandbox",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    # WebGL without a GPU: Chromium's software renderer.
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
]


def main():
    report, shots = Path(sys.argv[1]), Path(sys.argv[2])
    shots.mkdir(parents=True, exist_ok=True)
    qc = json.loads((report / "qc.json").read_text())
    out = {}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
        page = browser.new_page(viewport={"width": 1300, "height": 1100})
        problems = []
        page.on(
            "console",
            lambda m: problems.append(f"console {m.type}: {m.text}")
            if m.type in ("error", "warning")
            else None,
        )
        page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
        page.goto((report / "index.html").resolve().as_uri())
        page.wait_for_function("window.fdlsViewer && window.fdlsViewer.ready", timeout=60000)
        out["gl"] = page.evaluate("window.fdlsViewer.gl")
        out["panels"] = page.evaluate("window.fdlsViewer.panels")
        canvas = page.locator("canvas.view").first
        canvas.scroll_into_view_if_needed()

        # Two frames: the first, and the one where the truth (or the solve)
        # is furthest from it.
        rows = qc["truth"] or qc["curves"][0][1]
        first = rows[0]
        moved = [sum(abs(a - b) for a, b in zip(r, first)) if r else 0 for r in rows]
        b = max(range(len(moved)), key=lambda i: moved[i])
        out["frames_compared"] = [qc["frames"][0], qc["frames"][b]]

        def shot(i, name):
            page.evaluate(f"window.fdlsViewer.setFrame({i})")
            png = canvas.screenshot()
            (shots / name).write_bytes(png)
            return Image.open(io.BytesIO(png)).convert("RGB")

        a0, bb, a1 = shot(0, "frame_a.png"), shot(b, "frame_b.png"), shot(0, "frame_a_again.png")
        out["same_frame_identical"] = ImageChops.difference(a0, a1).getbbox() is None
        diff = np.asarray(ImageChops.difference(a0, bb).convert("L")) > 24
        out["changed_fraction"] = float(diff.mean())
        # Where the face moved: the front view's points that moved over 2 px
        # between the two frames, widened by a few pixels.
        pa = page.evaluate("window.fdlsViewer.projectFront(0, 0)")
        pb = page.evaluate(f"window.fdlsViewer.projectFront(0, {b})")
        mask = Image.new("L", a0.size, 0)
        draw = ImageDraw.Draw(mask)
        for (xa, ya), (xb, yb) in zip(pa, pb):
            if (xa - xb) ** 2 + (ya - yb) ** 2 > 4:
                for x, y in ((xa, ya), (xb, yb)):
                    draw.ellipse((x - 8, y - 8, x + 8, y + 8), fill=255)
        mask = np.asarray(mask) > 0
        front = np.zeros_like(diff)
        front[:, : diff.shape[1] // 2] = True
        changed = diff & front
        out["front_changed_pixels"] = int(changed.sum())
        out["front_changed_where_face_moved"] = float((changed & mask).sum() / max(1, changed.sum()))

        # The scrubber, by its input event.
        def frame_label():
            return page.locator("#frame-label").inner_text()

        def cursor_x():
            return float(page.locator("svg[data-x0] line.cursor").first.get_attribute("x1"))

        x_before = cursor_x()
        page.evaluate(
            "(() => { const s = document.getElementById('scrub'); s.value = '37';"
            " s.dispatchEvent(new Event('input', {bubbles: true})); })()"
        )
        out["scrub_label"] = frame_label()
        out["scrub_index"] = page.evaluate("window.fdlsViewer.frame()")
        out["cursor_moved"] = cursor_x() != x_before
        svg = page.locator("svg[data-x0]").first
        x0, x1, l, r = (float(svg.get_attribute(k)) for k in ("data-x0", "data-x1", "data-l", "data-r"))
        out["cursor_expected"] = l + (qc["frames"][37] - x0) / (x1 - x0) * (r - l)
        out["cursor_x"] = cursor_x()

        # Stepping, by button and by key.
        page.click("#next")
        out["after_next"] = page.evaluate("window.fdlsViewer.frame()")
        page.click("#prev")
        page.click("#prev")
        out["after_prev_prev"] = page.evaluate("window.fdlsViewer.frame()")
        page.keyboard.press("ArrowRight")
        out["after_key_right"] = page.evaluate("window.fdlsViewer.frame()")

        # Play, then pause.
        start = page.evaluate("window.fdlsViewer.frame()")
        page.click("#play")
        page.wait_for_timeout(800)
        out["playing"] = page.evaluate("window.fdlsViewer.playing()")
        out["advanced_by"] = page.evaluate("window.fdlsViewer.frame()") - start
        page.click("#play")
        paused_at = page.evaluate("window.fdlsViewer.frame()")
        page.wait_for_timeout(400)
        out["paused"] = not page.evaluate("window.fdlsViewer.playing()")
        out["still_after_pause"] = page.evaluate("window.fdlsViewer.frame()") == paused_at

        # Each suggested-anchor mark, in rank order, takes the viewer there.
        marks = page.locator("#marks .mark.suggested")
        out["suggested_marks"] = []
        for k in range(marks.count()):
            m = marks.nth(k)
            m.click()
            out["suggested_marks"].append(
                {"text": m.inner_text(), "frame": float(m.get_attribute("data-frame")), "label": frame_label()}
            )
        out["worst_marks"] = page.locator("#marks .mark.worst").count()
        # A frame number in the worst-frames table jumps too.
        link = page.locator("#worst + p + table a[data-goto]").first
        target = link.get_attribute("data-goto")
        link.click()
        out["worst_link"] = [target, frame_label()]
        out["problems"] = problems
        browser.close()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
