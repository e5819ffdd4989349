"""The guide in docs/ cannot rot: every ```bash block of every page runs, in a temp folder laid
out as the page says (the checkout's configs/, and the board images, the recorded run and the
UTM export that a page takes as given, made here), on the simulated rig.

Blocks that need real hardware are marked ``<!-- no-test: why -->`` on the line before; they are
few and each says why. The pages run side by side (their commands mostly wait on the simulated
devices' clocks), each block in its page's folder, in order, with ``bash -e -o pipefail``."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from daemon.utm_import import read_run_signals
from rundata import demo_config, strainwatch

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
BLOCK = re.compile(r"(?:<!--\s*no-test:\s*(?P<why>[^>]*?)\s*-->\s*\n)?```bash\n(?P<code>.*?)```",
                   re.DOTALL)
MAX_UNTESTED = 4  # blocks that need real hardware, over the whole guide


@dataclass(frozen=True)
class Block:
    page: str
    line: int
    code: str
    no_test: str | None


def page_blocks(path: Path) -> list[Block]:
    text = path.read_text(encoding="utf-8")
    return [Block(path.name, text.count("\n", 0, m.start("code")) + 1, m.group("code"),
                  m.group("why")) for m in BLOCK.finditer(text)]


PAGES = sorted(p for p in DOCS.glob("*.md") if page_blocks(p))


# --- what the pages take as given -----------------------------------------------------------
def _board_images(folder: Path) -> None:
    """Ten rendered views of a 9 x 6 checkerboard of 20 mm squares (board/), and one lying on the
    specimen plane (plane.png), as a 640 x 480 camera with some barrel distortion sees them."""
    from dic_core.synthetic_targets import (CameraModel, Checkerboard, calibration_poses,
                                            plane_pose, pose_on_plane, render_plane)

    camera = CameraModel(640, 480, fx=820.0, fy=820.0, cx=322.0, cy=241.0, k1=-0.1, k2=0.05)
    board = Checkerboard(cols=9, rows=6, square_mm=20.0)
    rng = np.random.default_rng(0)
    (folder / "board").mkdir()
    poses = calibration_poses(10, board_centre_mm=(80, 50), distance_mm=520, spread_mm=(90, 60),
                              seed=3)
    for k, pose in enumerate(poses):
        cv2.imwrite(str(folder / "board" / f"view{k:02d}.png"),
                    render_plane(camera, pose, board, supersample=2, noise_sigma=1.0, rng=rng))
    specimen = plane_pose(distance_mm=520, tilt_x_deg=3, roll_deg=-1.0)
    cv2.imwrite(str(folder / "plane.png"),
                render_plane(camera, pose_on_plane(specimen, offset_mm=(-80, -50)), board,
                             supersample=2, noise_sigma=1.0, rng=rng))


def _recorded_run(folder: Path) -> Path:
    """A run that loads the specimen (the demo rig at 20x on the wall clock, 1 s at rest after
    arming, 50 frames in lock-step: every one analysed; the elastic range and the
    yield), as run/."""
    cfg = demo_config(folder, speed=20.0, grid=False, simulation={"hold_s": 1.0})
    r = strainwatch("run", "-c", str(cfg), "--headless", "--frames", "50", "--out",
                    str(folder / "run"), "--socket", str(folder / "ctl.sock"))
    assert r.returncode == 0, r.stdout[-1000:] + r.stderr[-2000:]
    (folder / "config.yaml").unlink()
    return folder / "run"


def _bluehill_export(path: Path, run: Path) -> None:
    """The machine's own export of the same test: Bluehill style, a unit row, load in kN, 10 Hz
    on the controller's clock, which started 2.5 s before strainwatch got its first sample."""
    signals = read_run_signals(run / "run.mcap")
    t = np.arange(0.0, signals.load_t[-1] - signals.load_t[0] - 2.6, 0.1)
    load = np.interp(t + signals.load_t[0] + 2.5, signals.load_t, signals.load_n)
    lines = ['"Results Table 1"', '"Specimen label","S-001"', "",
             '"Time","Extension","Load"', '"(s)","(mm)","(kN)"']
    lines += [f'"{a:.3f}","{0.02 * a:.5f}","{b / 1e3:.5f}"' for a, b in zip(t, load)]
    path.write_text("\n".join(lines) + "\n")


def _given(page: str, folder: Path, run: Path) -> None:
    (folder / "configs").symlink_to(REPO / "configs")
    if page == "calibration.md":
        _board_images(folder)
    if page in ("first-test-utm-export.md", "results-and-report.md"):
        shutil.copytree(run, folder / "run")
    if page == "first-test-utm-export.md":
        _bluehill_export(folder / "export.csv", folder / "run")


@dataclass(frozen=True)
class Ran:
    block: Block
    returncode: int
    output: str


def _run_page(path: Path, folder: Path, run: Path | None) -> list[Ran]:
    _given(path.name, folder, run)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
               STRAINWATCH_DOCS_TEST="1")
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    done = []
    for block in page_blocks(path):
        if block.no_test is not None:
            continue
        r = subprocess.run(["bash", "-e", "-o", "pipefail", "-c", block.code], cwd=folder,
                           env=env, capture_output=True, text=True, timeout=300)
        done.append(Ran(block, r.returncode, r.stdout + r.stderr))
        if r.returncode:
            break  # the page's later blocks build on this one
    return done


@pytest.fixture(scope="module")
def ran(tmp_path_factory) -> dict[str, list[Ran]]:
    """Every page run, side by side; the pages that take a recorded run wait for it."""
    base = tmp_path_factory.mktemp("docs")
    with ThreadPoolExecutor(max_workers=len(PAGES) + 1) as pool:
        (base / "given").mkdir()
        run = pool.submit(_recorded_run, base / "given")
        futures = {}
        for path in PAGES:
            folder = base / path.stem
            folder.mkdir()
            needs_run = path.name in ("first-test-utm-export.md", "results-and-report.md")
            futures[path.name] = pool.submit(
                lambda p=path, f=folder, n=needs_run: _run_page(p, f, run.result() if n else None))
        return {name: f.result() for name, f in futures.items()}


@pytest.mark.parametrize("page", [p.name for p in PAGES])
def test_every_command_of_the_page_runs(ran, page):
    for r in ran[page]:
        assert r.returncode == 0, (f"docs/{page} line {r.block.line}: exit {r.returncode}\n"
                                   f"{r.block.code}\n--- output ---\n{r.output[-3000:]}")
    tested = [b for b in page_blocks(DOCS / page) if b.no_test is None]
    assert len(ran[page]) == len(tested)


def test_what_the_pages_print_is_what_they_say(ran):
    """A few figures the pages quote, in the output of the commands they quote them from."""
    out = {page: "\n".join(r.output for r in rs) for page, rs in ran.items()}
    assert "wrote cal.yaml" in out["calibration.md"]
    assert "offset found:" in out["first-test-utm-export.md"]
    assert "overall:" in out["troubleshooting.md"]
    assert "speckle size" in out["specimen.md"]
    assert "report in report" in out["results-and-report.md"]
    # "a test stopped early has E and Rp0.2 and says why the others are missing"
    assert re.search(r"^\s*E\s+\d+ ± \d+\s+MPa", out["results-and-report.md"], re.M)
    assert re.search(r"^\s*Rm\s+-\s+MPa\s+no maximum force", out["results-and-report.md"], re.M)
    # "a new run folder ... every frame", with the grid the edited config asks for
    assert re.search(r"frames: 50 in the log, 50 analysed", out["results-and-report.md"])
    assert "re-analysed run -> run-finer" in out["results-and-report.md"]
    # the export was written in kN from the run's own load: back in N, it matches to the noise
    mismatch = float(re.search(r"load mismatch after alignment: ([\d.]+) N RMS",
                               out["first-test-utm-export.md"]).group(1))
    assert mismatch < 1.0


def test_untested_blocks_are_few_and_say_why():
    untested = [b for p in PAGES for b in page_blocks(p) if b.no_test is not None]
    assert len(untested) <= MAX_UNTESTED, [f"{b.page}:{b.line}" for b in untested]
    for b in untested:
        assert len(b.no_test.split()) >= 3 and "need" in b.no_test, (
            f"docs/{b.page} line {b.line}: say why the block cannot run here "
            f"(<!-- no-test: needs ... -->), not {b.no_test!r}")


def test_the_index_links_every_page_and_the_readme_links_the_index():
    index = (DOCS / "index.md").read_text()
    linked = set(re.findall(r"\]\(([\w.-]+\.md)\)", index))
    pages = {p.name for p in DOCS.glob("*.md")} - {"index.md"}
    assert pages <= linked, f"pages not linked from docs/index.md: {sorted(pages - linked)}"
    assert linked <= pages | {"index.md"}, f"links to missing pages: {sorted(linked - pages)}"
    assert "docs/index.md" in (REPO / "README.md").read_text()
    for page in DOCS.glob("*.md"):  # links between pages land on pages that exist
        for target in re.findall(r"\]\(([\w.-]+\.md)(?:#[\w-]+)?\)", page.read_text()):
            assert (DOCS / target).exists(), f"docs/{page.name} links to missing {target}"
