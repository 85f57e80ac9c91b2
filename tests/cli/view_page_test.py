"""view.html of a real run in headless Chromium, driven through chromedriver's WebDriver HTTP API (standard library).

  python3 view_page_test.py AFG MODEL_DIR WORK_DIR

Makes a run (`afg run --model MODEL_DIR` on 8 synthetic frames), rewrites its page with a point cap (`afg view
--max-points`), loads it and checks, against what the run's files say:
  - no console errors or warnings of level SEVERE while the page loads and is used;
  - the 3D canvas is not blank (pixel variance of its screenshot) and the page states the point count shown / total;
  - the slider, moved by key presses as a user would, highlights the camera of the chosen frame (its position is
    that frame's camera centre in trajectory.txt), moves the α/β marker, and changes the picture;
  - the confidence colouring changes the picture; the page loads nothing else (Resource Timing is empty).
Exits 77 (a ctest SKIP) naming what is missing when chromium, chromedriver or three.js (libjs-three) are absent.
"""
import base64
import json
import os
import re
import shutil
import socket
import struct
import subprocess
import sys
import time
import urllib.request
import zlib

SKIP = 77


def skip(why):
    print("SKIP: " + why)
    sys.exit(SKIP)


def fail(why):
    print("FAIL: " + why)
    sys.exit(1)


def png_pixels(data):
    """(width, height, channels, rows of bytes) of an 8-bit non-interlaced RGB/RGBA PNG."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    pos, idat, w = 8, b"", None
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", body)
            assert depth == 8 and ctype in (2, 6) and interlace == 0, "unsupported PNG layout"
            ch = 3 if ctype == 2 else 4
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw, stride, rows, prev = zlib.decompress(idat), w * ch, [], bytearray(w * ch)
    for y in range(h):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - ch] if i >= ch else 0
            b, c = prev[i], prev[i - ch] if i >= ch else 0
            if f == 1: line[i] = (line[i] + a) & 255
            elif f == 2: line[i] = (line[i] + b) & 255
            elif f == 3: line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append(bytes(line))
        prev = line
    return w, h, ch, rows


def grey_stats(png):
    """Variance of the grey level and number of distinct RGB colours."""
    w, h, ch, rows = png_pixels(png)
    vals, colours = [], set()
    for row in rows:
        for x in range(0, w * ch, ch):
            r, g, b = row[x], row[x + 1], row[x + 2]
            vals.append((r + g + b) / 3)
            colours.add((r, g, b))
    mean = sum(vals) / len(vals)
    return sum((v - mean) ** 2 for v in vals) / len(vals), len(colours)


class WebDriver:
    def __init__(self, driver, chromium):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.proc = subprocess.Popen([driver, "--port=%d" % self.port], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for _ in range(100):
            try:
                if self.call("GET", "/status")["value"]["ready"]:
                    break
            except OSError:
                pass
            time.sleep(0.1)
        else:
            self.quit()
            fail("chromedriver did not start")
        caps = {"browserName": "chrome", "goog:loggingPrefs": {"browser": "ALL"},
                "goog:chromeOptions": {"binary": chromium, "args": [
                    "--headless=new", "--no-sandbox", "--window-size=1200,800", "--use-angle=swiftshader",
                    "--enable-unsafe-swiftshader", "--disable-dev-shm-usage", "--allow-file-access-from-files"]}}
        self.sid = self.call("POST", "/session", {"capabilities": {"alwaysMatch": caps}})["value"]["sessionId"]

    def call(self, method, path, body=None):
        req = urllib.request.Request("http://127.0.0.1:%d%s" % (self.port, path), method=method,
                                     data=None if body is None else json.dumps(body).encode(),
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=120) as r:
                return json.loads(r.read())
        except urllib.error.HTTPError as e:
            raise RuntimeError("WebDriver %s %s: %s" % (method, path, e.read().decode()[:500]))

    def s(self, method, path, body=None):
        return self.call(method, "/session/%s%s" % (self.sid, path), body)["value"]

    def js(self, script, *args):
        return self.s("POST", "/execute/sync", {"script": script, "args": list(args)})

    def element(self, css):
        v = self.s("POST", "/element", {"using": "css selector", "value": css})
        return next(iter(v.values()))

    def keys(self, element, text):
        self.s("POST", "/element/%s/value" % element, {"text": text})

    def screenshot(self, element):
        return base64.b64decode(self.s("GET", "/element/%s/screenshot" % element))

    def log(self):
        return self.s("POST", "/se/log", {"type": "browser"})

    def quit(self):
        try:
            if getattr(self, "sid", None):
                self.call("DELETE", "/session/" + self.sid)
        finally:
            self.proc.terminate()
            self.proc.wait(10)


def main():
    afg, model, work = sys.argv[1:]
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver") or ("/usr/bin/chromedriver" if os.path.exists("/usr/bin/chromedriver") else None)
    if not chromium:
        skip("chromium is not installed (apt-get install chromium)")
    if not driver:
        skip("chromedriver is not installed (apt-get install chromium-driver)")
    if not os.path.exists("/usr/share/javascript/three/three.min.js"):
        skip("three.js is not installed (apt-get install libjs-three)")

    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(work)
    run = os.path.join(work, "run")
    subprocess.run([afg, "run", "--model", model, "--input", "synthetic:room,frames=8,size=128x96,seed=1", "--rule",
                    "afg-pose", "--no-depth", "--quiet", "--out", run], check=True)
    page = os.path.join(run, "view.html")
    if not os.path.exists(page):
        fail("afg run wrote no view.html")
    with open(os.path.join(run, "points.ply"), "rb") as f:
        total = int(re.search(rb"element vertex (\d+)", f.read(512)).group(1))
    cap = 2000
    if total <= cap:
        fail("the run's cloud (%d points) is too small to test the cap of %d" % (total, cap))
    subprocess.run([afg, "view", run, "--max-points", str(cap)], check=True, stdout=subprocess.DEVNULL)
    poses = [list(map(float, l.split()[1:4])) for l in open(os.path.join(run, "trajectory.txt")) if not l.startswith("#")]
    alpha = [float(l.split(",")[2]) for l in open(os.path.join(run, "gates.csv")) if l[:1].isdigit()]
    frames = len(poses)

    wd = WebDriver(driver, chromium)
    problems = []
    try:
        wd.s("POST", "/url", {"url": "file://" + os.path.abspath(page)})
        for _ in range(300):
            if wd.js("return !!(window.afgView && window.afgView.ready);"):
                break
            time.sleep(0.1)
        else:
            problems.append("the page never became ready (window.afgView.ready)")
        loaded = wd.js("return performance.getEntriesByType('resource').map((e) => e.name);")
        if loaded:
            problems.append("the page loaded other resources: %s" % loaded[:5])
        canvas = wd.element("#view canvas")
        before = wd.screenshot(canvas)
        var, colours = grey_stats(before)
        print("canvas: grey variance %.1f, %d colours" % (var, colours))
        if var < 20 or colours < 50:
            problems.append("the 3D canvas looks blank (grey variance %.1f, %d colours)" % (var, colours))
        count = wd.js("return document.getElementById('cloud-count').textContent;")
        want = "showing %s of %s points" % (format(cap, ","), format(total, ","))
        if want not in count:
            problems.append("the page says %r, want %r" % (count, want))

        slider = wd.element("#slider")
        for key, frame in (("\ue010", frames - 1), ("\ue012", frames - 2)):  # End, then ArrowLeft
            wd.keys(slider, key)
            st = wd.js("const v = window.afgView, e = v.highlight.matrixWorld.elements;"
                       "return {frame: v.state.frame, marker: v.state.markerFrame, at: [e[12], e[13], e[14]],"
                       "        label: document.getElementById('frame-label').textContent};")
            want_at = poses[frame]
            err = max(abs(a - b) for a, b in zip(st["at"], want_at))
            print("slider -> frame %d: highlighted camera at %s (trajectory.txt %s), label %r" %
                  (st["frame"], st["at"], want_at, st["label"]))
            if st["frame"] != frame or st["marker"] != frame:
                problems.append("after the key press the page is at frame %s, marker %s; want %d" % (st["frame"], st["marker"], frame))
            if err > 1e-4 * max(1.0, max(abs(x) for x in want_at)):
                problems.append("frame %d: highlighted camera at %s, trajectory.txt says %s" % (frame, st["at"], want_at))
            if ("α = %.4f" % alpha[frame]) not in st["label"]:
                problems.append("frame %d: label %r lacks α = %.4f from gates.csv" % (frame, st["label"], alpha[frame]))
        moved = wd.screenshot(canvas)
        if moved == before:
            problems.append("moving the slider did not change the picture")
        wd.js("document.querySelector('input[value=confidence]').click();")
        if wd.js("return window.afgView.state.colour;") != "confidence":
            problems.append("the confidence colouring could not be chosen")
        elif wd.screenshot(canvas) == moved:
            problems.append("the confidence colouring did not change the picture")
        wd.js("document.querySelector('input[value=image]').click();")
        errors = [e for e in wd.log() if e.get("level") == "SEVERE"]
        for e in errors:
            problems.append("console: " + e.get("message", "")[:300])
    finally:
        wd.quit()
    if problems:
        fail("\n  ".join(problems))
    print("ok: %d frames, %d of %d points shown" % (frames, cap, total))


if __name__ == "__main__":
    main()
