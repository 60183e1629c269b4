"""Regenerate the paper reproduction page: run ``canhil paper`` and write ``docs/paper-results.md`` (its
``results.md``, with the date and host) and the figures of the axle reading into ``docs/paper-results/``.

Run from the checkout, in its virtual environment:

    python docs/_tools/paper_page.py            # the whole experiment (about a minute of CPU)
    python docs/_tools/paper_page.py --quick    # the quick version, for a look

The page is committed as it was generated: its numbers are those of the run it names, not of the build.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from host import REPO, canhil_command, stamp

PAGE = REPO / "docs" / "paper-results.md"
FIGURES = REPO / "docs" / "paper-results"
# the figures shown on the page, in this order (the paper's numbers); the rest stay in the run's folder
SHOWN = ("fig07_slc_yaw_rate", "fig04_slc_front_lateral_force", "fig14_dlc_yaw_rate", "fig11_dlc_front_lateral_force")


def _demote(markdown: str) -> str:
    """results.md's headings one level down, under the page's own title."""
    return re.sub(r"^(#+) ", lambda m: "#" + m.group(1) + " ", markdown, flags=re.M)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="canhil paper --quick (the single lane change only)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes of canhil paper (default 2)")
    args = ap.parse_args()
    when = stamp()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "paper"
        command = ["paper", "--out", str(out), "--jobs", str(args.jobs)] + (["--quick"] if args.quick else [])
        start = time.perf_counter()
        done = subprocess.run([*canhil_command(), *command], capture_output=True, text=True)
        wall = time.perf_counter() - start
        if done.returncode != 0:
            sys.exit(f"canhil {' '.join(command)} failed ({done.returncode}): {done.stderr.strip()[-500:]}")
        if FIGURES.exists():
            shutil.rmtree(FIGURES)
        FIGURES.mkdir(parents=True)
        shown = []
        for png in sorted((out / "figures").rglob("*.png")):
            if png.parent.name == "axle" or png.parent == out / "figures":
                shutil.copyfile(png, FIGURES / png.name)
                shown.append(png.name)
        results = (out / "results.md").read_text(encoding="utf-8")
    quick = " --quick" if args.quick else ""
    lines = [
        "# Paper reproduction", "",
        f"`canhil paper{quick}` run by `python docs/_tools/paper_page.py{quick}` in {wall:.0f} s of wall time. "
        f"{when} Regenerate it the same way; the numbers below are those of that run.", "",
        "## Figures (axle reading)", "",
    ]
    for stem in SHOWN + ("loop_delay_histogram",):
        if f"{stem}.png" in shown:
            lines += [f"![{stem}](paper-results/{stem}.png)", ""]
    others = [name for name in shown if name[:-4] not in SHOWN + ("loop_delay_histogram",)]
    if others:
        lines += ["The other figures of the run: " + ", ".join(f"[{n[:-4]}](paper-results/{n})" for n in others)
                  + ".", ""]
    lines += ["## The report of the run (`results.md`)", "", _demote(results).strip(), ""]
    PAGE.write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {PAGE.relative_to(REPO)} and {len(shown)} figures in {FIGURES.relative_to(REPO)}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
