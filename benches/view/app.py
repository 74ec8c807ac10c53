"""Drives a Foxglove-protocol app (Lichtblick's web build) in headless Chromium
against a live watch, as a person would: opens the app on the watch, imports a
layout, then every PERIOD seconds records the tab's JS heap and the alerts the
app shows, and at the end takes a screenshot. Needs Chromium and
`pip install websockets`; the app is a directory of static files (Lichtblick's
`yarn web:build:prod` writes web/.webpack).

usage: [GC=0] app.py APP_DIR WS_URL LAYOUT.json SECONDS OUT_PREFIX
writes OUT_PREFIX.json (heap samples, alerts, panels), OUT_PREFIX.png (half
way) and OUT_PREFIX.end.png (the problems list at the end)
"""

import asyncio
import base64
import functools
import http.server
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

import websockets

PERIOD = 30


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve(directory):
    port = free_port()
    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    handler = functools.partial(Quiet, directory=directory)
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", port), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd, port


class Tab:
    """One page over the DevTools protocol."""

    def __init__(self, ws):
        self.ws = ws
        self.next = 0
        self.events = []

    async def call(self, method, **params):
        self.next += 1
        mine = self.next
        await self.ws.send(json.dumps({"id": mine, "method": method, "params": params}))
        while True:
            msg = json.loads(await self.ws.recv())
            if msg.get("id") == mine:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    async def js(self, expr):
        r = await self.call(
            "Runtime.evaluate", expression=expr, awaitPromise=True, returnByValue=True
        )
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expr[:60]}: {r['exceptionDetails']}")
        return r["result"].get("value")

    async def until(self, expr, seconds, what):
        end = time.time() + seconds
        while time.time() < end:
            if await self.js(expr):
                return
            await asyncio.sleep(0.5)
        await self.screenshot(f"/tmp/formation-app-no-{what.replace(' ', '-')}.png")
        for e in self.events:
            if e.get("method") in ("Runtime.exceptionThrown", "Log.entryAdded", "Runtime.consoleAPICalled"):
                print(json.dumps(e["params"])[:3000], file=sys.stderr)
        raise RuntimeError(f"no {what} after {seconds} s (screenshot in /tmp)")

    async def click(self, text, seconds=20):
        """Clicks what shows `text`, as a mouse would."""
        end = time.time() + seconds
        while True:
            at = await self.js(f"({FIND_TEXT})({json.dumps(text)})")
            if at:
                break
            if time.time() > end:
                await self.screenshot(f"/tmp/formation-app-no-{text[:12].replace(' ', '-')}.png")
                raise RuntimeError(f"nothing shows {text!r} after {seconds} s (screenshot in /tmp)")
            await asyncio.sleep(0.5)
        for kind in ("mousePressed", "mouseReleased"):
            await self.call(
                "Input.dispatchMouseEvent", type=kind, x=at[0], y=at[1], button="left", clickCount=1
            )

    async def screenshot(self, path):
        shot = await self.call("Page.captureScreenshot", format="png")
        open(path, "wb").write(base64.b64decode(shot["data"]))


# Where the element showing `text` (a tab, a button, a menu item) is, if shown.
FIND_TEXT = """(text) => {
  const el = [...document.querySelectorAll('[role=tab], button, [role=button], [role=menuitem], li, span, p, div')]
    .find(e => e.innerText && e.innerText.trim().startsWith(text) && e.getBoundingClientRect().width > 0
               && [...e.children].every(c => !c.innerText || !c.innerText.trim().startsWith(text)));
  if (!el) return null;
  const r = el.getBoundingClientRect();
  return [r.x + r.width / 2, r.y + r.height / 2];
}"""

# The problems tab's badge and the texts of its list, read from the DOM.
ALERTS = """(() => {
  const tab = [...document.querySelectorAll('[role=tab]')].find(t => t.textContent.startsWith('Problems'));
  return tab ? tab.textContent.replace('Problems', '').trim() : null;
})()"""


async def drive(app_url, layout, seconds, out):
    port = free_port()
    profile = tempfile.mkdtemp(prefix="formation-app-")
    chrome = shutil.which("chromium") or shutil.which("chromium-browser")
    proc = subprocess.Popen(
        [
            chrome,
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--enable-unsafe-swiftshader",
            f"--remote-debugging-port={port}",
            f"--user-data-dir={profile}",
            "--window-size=1800,1100",
            "about:blank",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        for _ in range(100):
            try:
                targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json"))
                page = next(t for t in targets if t["type"] == "page")
                break
            except Exception:
                time.sleep(0.2)
        async with websockets.connect(
            page["webSocketDebuggerUrl"], max_size=None, ping_interval=None
        ) as ws:
            tab = Tab(ws)
            await tab.call("Page.enable")
            await tab.call("Runtime.enable")
            await tab.call("Log.enable")
            await tab.call("Performance.enable")
            await tab.call(
                "Emulation.setDeviceMetricsOverride",
                width=1800,
                height=1100,
                deviceScaleFactor=1,
                mobile=False,
            )
            await tab.call("Page.navigate", url=app_url)
            await tab.until("document.readyState === 'complete'", 60, "page")
            await tab.until(
                "[...document.querySelectorAll('[role=tab]')].some(t => t.textContent.startsWith('Layouts'))",
                60,
                "Layouts tab",
            )
            # The layout, as the file picker would give it.
            text = json.dumps(open(layout).read())
            await tab.js(
                "window.showOpenFilePicker = async () => [{ getFile: async () => "
                f"new File([{text}], 'layout.json', {{type: 'application/json'}}) }}]; true"
            )
            await tab.click("Layouts")
            await tab.click("Import from file")
            await asyncio.sleep(3)
            # The page's console from here on would pile up unread.
            await tab.call("Log.disable")
            await tab.call("Runtime.disable")
            tab.events.clear()
            started = time.time()
            samples = []
            mid_shot = False
            while True:
                t = time.time() - started
                # What the tab holds, not the garbage it has yet to collect
                # (GC=0 leaves the tab's collector alone).
                if os.environ.get("GC", "1") != "0":
                    await tab.call("HeapProfiler.collectGarbage")
                metrics = {m["name"]: m["value"] for m in (await tab.call("Performance.getMetrics"))["metrics"]}
                samples.append(
                    {
                        "t": round(t, 1),
                        "js_heap_mb": round(metrics.get("JSHeapUsedSize", 0) / 1e6, 1),
                        "dom_nodes": metrics.get("Nodes"),
                        "alerts": await tab.js(ALERTS),
                    }
                )
                print(json.dumps(samples[-1]), flush=True)
                if t >= seconds / 2 and not mid_shot:
                    # Half way, the fleet in full course.
                    await tab.screenshot(out + ".png")
                    mid_shot = True
                if t >= seconds:
                    break
                await asyncio.sleep(min(PERIOD, seconds - t))
            await tab.click("Problems")
            await asyncio.sleep(1)
            alerts = await tab.js(
                "[...document.querySelectorAll('li, [role=listitem]')].map(e => e.innerText).filter(t => t).slice(0, 20)"
            )
            await tab.screenshot(out + ".end.png")
            panels = await tab.js(
                "[...document.querySelectorAll('[data-testid=panel-mouseenter-container], .mosaic-window-title')].length"
            )
            json.dump(
                {"samples": samples, "alerts": alerts, "panels": panels},
                open(out + ".json", "w"),
                indent=1,
            )
    finally:
        proc.terminate()
        proc.wait()
        shutil.rmtree(profile, ignore_errors=True)


def main():
    app_dir, ws_url, layout, seconds, out = sys.argv[1:6]
    httpd, port = serve(app_dir)
    url = f"http://127.0.0.1:{port}/?ds=foxglove-websocket&ds.url={ws_url}"
    try:
        asyncio.run(drive(url, layout, float(seconds), out))
    finally:
        httpd.shutdown()


if __name__ == "__main__":
    main()
