"""Drives a running dice-view with real X input (xdotool under Xvfb) and reads what it shows
from its --probe file: where each widget is, its view state, its status and timings.
Used by tests/view_input.py (the real-input test) and scripts/measure_view.py (the interaction
timings in docs/performance.md)."""
import json
import os
import subprocess
import sys
import time


class Viewer:
    def __init__(self, command, out, width, height, png_check=None):
        """Starts `command` (dice-view and its flags, without --probe) writing its probe and
        log under `out`."""
        os.makedirs(out, exist_ok=True)
        self.out, self.width, self.height, self.png_check = out, width, height, png_check
        self.probe_path = os.path.join(out, "probe.json")
        if os.path.exists(self.probe_path):
            os.remove(self.probe_path)
        self.step = "start"
        self.env = dict(os.environ)
        # Under the sanitizer build the GL stack's exit-time allocations are not ours to report.
        self.env["ASAN_OPTIONS"] = self.env.get("ASAN_OPTIONS", "") + ":detect_leaks=0"
        self.log = open(os.path.join(out, "viewer.log"), "w")
        self.proc = subprocess.Popen(
            [*command, "--window-size", f"{width}x{height}", "--ui-scale", "1",
             "--probe", self.probe_path],
            stdout=self.log, stderr=subprocess.STDOUT, env=self.env)

    def fail(self, message):
        print(f"FAIL [{self.step}]: {message}")
        subprocess.run(["import", "-window", "root", os.path.join(self.out, "failure.png")],
                       env=self.env)
        try:
            print(open(os.path.join(self.out, "viewer.log")).read()[-3000:])
        except OSError:
            pass
        if self.proc.poll() is None:
            self.proc.kill()
        sys.exit(1)

    def alive(self):
        if self.proc.poll() is not None:
            self.fail(f"dice-view exited with {self.proc.returncode}")

    def probe(self):
        try:
            with open(self.probe_path) as f:
                return json.load(f)
        except (OSError, ValueError):
            return None

    def wait_for(self, condition, what, timeout=120, poll=0.1):
        """Polls the probe until condition(probe) holds; the viewer must stay alive meanwhile."""
        start = time.time()
        while time.time() - start < timeout:
            self.alive()
            p = self.probe()
            if p is not None:
                try:
                    if condition(p):
                        return p
                except (KeyError, TypeError, IndexError):
                    pass
            time.sleep(poll)
        self.fail(f"timed out after {timeout} s waiting for {what}; last probe status: "
                  f"{(self.probe() or {}).get('status')}")

    @staticmethod
    def idle(p):
        s = p["status"]
        return s["prediction"] and not s["predicting"] and not s["evaluating"]

    def xdo(self, *args):
        subprocess.run(["xdotool", *map(str, args)], check=True, env=self.env)

    def widget(self, name, p=None):
        p = p or self.probe()
        rect = p["widgets"].get(name)
        if rect is None:
            self.fail(f"no widget '{name}' on screen; visible: {sorted(p['widgets'])[:60]}")
        return rect

    def click_at(self, x, y, button=1):
        self.xdo("mousemove", int(x), int(y))
        time.sleep(0.15)  # the viewer sees the hover before the press, as with a hand on a mouse
        self.xdo("click", button)
        time.sleep(0.2)

    def click(self, name, where=0.5, p=None):
        x0, y0, x1, y1 = self.widget(name, p)
        self.click_at(x0 + where * (x1 - x0), 0.5 * (y0 + y1))

    def key(self, name, hold_ms=None):
        if hold_ms is None:
            self.xdo("key", "--delay", "0", name)
        else:
            self.xdo("keydown", name)
            time.sleep(hold_ms / 1000)
            self.xdo("keyup", name)

    def frames_pass(self, n):
        """Waits until the viewer has drawn n more frames."""
        start = self.probe()["status"]["frame"]
        self.wait_for(lambda p: p["status"]["frame"] >= start + n, f"{n} frames", timeout=30)

    def type_into(self, name, text, where=0.5):
        """Clicks a text field, waits for its cursor (ImGui 1.86 drops characters typed before
        the field is active, as a user who types before the cursor shows would see), selects
        all, types, Enter. A few frames pass between the steps, as they do between a person's
        movements: a click still held in ImGui's eyes drags the selection back to the pointer."""
        x0, y0, x1, y1 = self.widget(name)
        self.click_at(x0 + where * (x1 - x0), 0.5 * (y0 + y1))
        self.wait_for(lambda p: p["status"]["text_input"], f"the cursor in {name}", timeout=20)
        self.frames_pass(3)
        # Ctrl held across frames, as a hand holds it (an instantaneous Ctrl+A from xdotool is
        # not always seen as a chord by ImGui 1.86).
        self.xdo("keydown", "ctrl")
        self.frames_pass(2)
        self.key("a")
        self.frames_pass(2)
        self.xdo("keyup", "ctrl")
        self.frames_pass(2)
        self.xdo("type", "--delay", "40", text)
        self.key("Return")
        # Enter comes after the text in the viewer's input order: once the field has let go,
        # all of the text is in.
        self.wait_for(lambda p: not p["status"]["text_input"], f"Enter to leave {name}",
                      timeout=30)

    def screenshot(self, name, path=None):
        path = path or os.path.join(self.out, name + ".png")
        subprocess.run(["import", "-window", "root", path], check=True, env=self.env)
        if self.png_check:
            r = subprocess.run([self.png_check, path, str(self.width), str(self.height)],
                               env=self.env)
            if r.returncode != 0:
                self.fail(f"screenshot {path} is blank or has the wrong size")
        return path

    def state(self, p=None):
        return (p or self.probe())["state"]

    def focus(self):
        """Gives the window keyboard focus (no window manager under Xvfb: a click on the
        canvas's corner)."""
        wid = subprocess.run(["xdotool", "search", "--sync", "--pid", str(self.proc.pid)],
                             capture_output=True, text=True, env=self.env).stdout.split()
        if wid:
            self.xdo("windowfocus", "--sync", wid[-1])
        x0, y0, x1, y1 = self.widget("canvas")
        self.click_at(x0 + 10, y1 - 10)
