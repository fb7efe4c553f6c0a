"""Photograph the committed leaderboard page in headless Chromium -> docs/img/leaderboard.png.

    python scripts/leaderboard_screenshot.py [PAGE] [OUT] [--width 1400 --height 900]

Needs Debian's chromium and chromium-driver and selenium (the dev extra); see
callibench/viz/browser.py. The page is opened from disk (file://), nothing is fetched.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("page", nargs="?", type=Path, default=REPO / "leaderboard" / "index.html")
    ap.add_argument("out", nargs="?", type=Path, default=REPO / "docs" / "img" / "leaderboard.png")
    ap.add_argument("--width", type=int, default=1400, help="window width, px")
    ap.add_argument("--height", type=int, default=900, help="window height, px")
    a = ap.parse_args(argv)
    from callibench.atomic import atomic_write
    from callibench.viz.browser import headless_chromium

    with headless_chromium(a.width, a.height) as d:
        d.get(a.page.resolve().as_uri())
        errors = [e for e in d.get_log("browser") if e.get("level") == "SEVERE"]
        if errors:
            print(f"{a.page}: console errors: {errors}", file=sys.stderr)
            return 1
        with tempfile.TemporaryDirectory() as tmp:
            shot = Path(tmp) / "shot.png"
            d.save_screenshot(str(shot))
            with atomic_write(a.out, "wb") as f:
                f.write(shot.read_bytes())
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
