"""Screenshot of a reconstruction.html in headless Chromium (issue 7: the HTML view renders).

    python bench/screenshot_html.py threeview-demo/reconstruction.html docs/figures/html_view.png

Needs Debian's chromium (`apt-get install chromium`). WebGL runs on SwiftShader (CPU).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path


def screenshot(html: Path, png: Path, size=(1280, 900)) -> Path:
    exe = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if exe is None:
        raise SystemExit("chromium not found: apt-get install chromium")
    png.parent.mkdir(parents=True, exist_ok=True)
    cmd = [exe, "--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
           f"--window-size={size[0]},{size[1]}", "--virtual-time-budget=15000", f"--screenshot={png.resolve()}",
           html.resolve().as_uri()]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    return png


if __name__ == "__main__":
    print(screenshot(Path(sys.argv[1]), Path(sys.argv[2])))
