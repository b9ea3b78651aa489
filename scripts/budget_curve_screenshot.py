"""The dashboard's budget curve and strongest attack at 1280x800 in headless Chromium (docs/dashboard-budget-curve.png).

``batlab serve`` on a fresh data folder, a workspace on coordination_ring, its viser scene in the browser; the
workspace computes its budget curve (the dashboard's protocol) and the strongest attack, then the panel is scrolled
to the curve and photographed. Usage: python scripts/budget_curve_screenshot.py OUT_DIR
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

from tests.cdp import Browser, find_chromium, png_colours, serving


def _post(url: str, body: dict, key: str | None = None) -> dict:
    headers = {"Content-Type": "application/json", **({"X-Workspace-Key": key} if key else {})}
    request = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST", headers=headers)
    return json.loads(urllib.request.urlopen(request, timeout=1800).read())


def _scroll_to(browser: Browser, text: str) -> bool:
    """Scroll viser's GUI panel so the folder titled ``text`` is at its top."""
    return browser.evaluate(f"""(() => {{ const e = [...document.querySelectorAll('*')].filter(
        n => n.textContent.trim() === {json.dumps(text)} && n.getBoundingClientRect().height > 0).pop();
        const panel = [...document.querySelectorAll('.mantine-ScrollArea-viewport')].find(
            p => p.scrollHeight > p.clientHeight + 100);
        if (!e || !panel) return false;
        panel.scrollTop += e.getBoundingClientRect().top - panel.getBoundingClientRect().top - 8; return true; }})()""")


def main(out_dir: Path) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    # one torch thread: on a 2-core machine shared with other work, two threads spin against each other
    with serving(Path(tempfile.mkdtemp(prefix="batlab-shot-")), env={"OMP_NUM_THREADS": "1"}) as (base, viser_url):
        workspace = _post(f"{base}/api/workspaces", {})
        url, key = f"{base}/api/workspaces/{workspace['id']}", workspace["key"]
        socket = viser_url.replace("http", "ws", 1) + f"/w/{workspace['id']}/{key}"
        browser = Browser(find_chromium(), width=1280, height=800)
        try:
            browser.set_viewport(1280, 800)
            browser.navigate(f"{viser_url}/?websocket={urllib.parse.quote(socket, safe='')}", settle_s=5)
            started = time.monotonic()
            shown = _post(f"{url}/budget-curve", {}, key)
            print(f"budget curve: {time.monotonic() - started:.0f} s", json.dumps(shown["budget_curve"])[:400])
            started = time.monotonic()
            strongest = _post(f"{url}/strongest", {}, key)["strongest"]
            print(f"strongest attack: {time.monotonic() - started:.0f} s", strongest)
            time.sleep(20)  # the kitchen fades in (software GL on a busy machine is slow)
            for name, folder in (("dashboard-budget-curve.png", "Budget curve"),
                                 ("dashboard-strongest.png", "Strongest attack")):
                assert _scroll_to(browser, folder), folder
                time.sleep(2)
                shot = browser.screenshot()
                assert png_colours(shot) > 100
                (out_dir / name).write_bytes(shot)
        finally:
            browser.close()


if __name__ == "__main__":
    main(Path(sys.argv[1]))
