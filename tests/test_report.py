"""``wamkit report``: a real evaluation folder (the scripted expert in Meta-World, clean and two
perturbed cells, one video each) becomes one HTML page that headless Chromium opens with nothing
fetched from elsewhere, whose tables match the episode records and whose H.264 videos decode."""

import json
import os
import shutil
from pathlib import Path

import pytest

from wamkit.cli import main

pytestmark = pytest.mark.sim

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]
VIDEO_STATE = """async () => Promise.all([...document.querySelectorAll('video')].map(v => new Promise(ok => {
    const done = () => ok({width: v.videoWidth, height: v.videoHeight, duration: v.duration, ready: v.readyState,
                           error: v.error && v.error.code, caption: v.parentElement.innerText});
    if (v.readyState >= 2) return done();
    v.addEventListener('loadeddata', done); v.addEventListener('error', done); setTimeout(done, 20000);
    v.preload = 'auto'; v.load();  // the page preloads metadata only: decode the first frame now
})))"""


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "eval"
    common = ["--checkpoint", "expert", "--tasks", "reach-v3", "push-v3", "--max-steps", "30", "--videos", "1",
              "--out", str(out), "--workers", "0"]
    assert main(["eval", *common, "--episodes", "2"]) == 0
    assert main(["eval", *common, "--suite", "robustness", "--axes", "lighting", "camera", "--levels", "1",
                 "--episodes", "1"]) == 0
    return out


def _browser():
    if not os.path.exists(CHROMIUM):  # the set-up warned when it could not install it
        pytest.skip(f"{CHROMIUM} is not installed (scripts/setup.sh installs Debian's chromium when run as root "
                    f"with the package mirror reachable)")
    from playwright.sync_api import sync_playwright

    return sync_playwright()


def test_the_report_opens_in_chromium_with_its_tables_and_playable_videos(evaluated, capsys):
    from wamkit.runtime.eval.summary import load_episodes

    assert main(["report", str(evaluated)]) == 0
    page_path = evaluated / "report.html"
    rows = load_episodes(evaluated)
    videos = sorted((evaluated / "videos").glob("*.mp4"))
    assert len(videos) == 6  # one per (cell, task): clean, lighting-1, camera-1 × 2 tasks
    assert f"({len(rows)} episodes in 3 cells, 6 videos)" in capsys.readouterr().out

    with _browser() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = browser.new_page()
            requests = []
            page.on("request", lambda r: requests.append(r.url))
            page.goto(page_path.as_uri())
            state = page.evaluate(VIDEO_STATE)
            cells = page.inner_text("#cells")
            axes = page.inner_text("#axes")
            plot = page.locator("#plot svg").count()
        finally:
            browser.close()

    assert requests == [page_path.as_uri()]  # self-contained: no other file, no network
    assert plot == 1
    assert len(state) == len(videos)
    for v in state:  # decoded by the browser: H.264 in MP4 plays
        assert v["error"] is None and v["ready"] >= 2 and v["width"] > 0 and v["height"] > 0, v
        assert v["duration"] > 0.5, v
    by_cell = {}
    for r in rows:
        by_cell.setdefault(r["cell"], []).append(r)
    lines = {line.split("\t")[0]: line.split("\t") for line in cells.splitlines()}
    for cell, rs in by_cell.items():
        assert lines[cell][-1] == str(len(rs))
        assert lines[cell][-2] == f"{100 * sum(r['success'] for r in rs) / len(rs):.0f} %"
    assert {line.split("\t")[0] for line in axes.splitlines()[1:]} == {"lighting", "camera"}
    first = {(r["cell"], r["task"]): r for r in rows if r["episode"] == 0}
    captions = sorted(v["caption"] for v in state)
    want = sorted(f"episode 0: {'success' if r['success'] else 'failure'}, {r['steps']} steps" for r in first.values()
                  if r["cell"] in {"clean", "lighting-1", "camera-1"})
    assert captions == want


def test_report_refusals_name_the_folder(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "not an evaluation folder (no episodes/" in capsys.readouterr().err
    (tmp_path / "episodes").mkdir()
    assert main(["report", str(tmp_path)]) == 2
    assert "no episode records yet" in capsys.readouterr().err
    (tmp_path / "episodes" / "clean" / "push-v3").mkdir(parents=True)
    (tmp_path / "episodes" / "clean" / "push-v3" / "000.json").write_text('{"cell": "clean", ')
    assert main(["report", str(tmp_path)]) == 2
    assert "a record is not JSON" in capsys.readouterr().err


def test_stray_videos_are_left_out_and_lerobot_eval_records_report(evaluated, tmp_path):
    """A video whose name names no cell is not listed; records written by lerobot-eval's env
    (no latency) still make a page."""
    copy = shutil.copytree(evaluated, tmp_path / "copy")
    shutil.copy(next((copy / "videos").glob("clean__*.mp4")), copy / "videos" / "foo__push-v3__000.mp4")
    for rec_path in (copy / "episodes").rglob("*.json"):
        rec = json.loads(rec_path.read_text())
        rec.pop("latency_ms", None)
        rec_path.write_text(json.dumps(rec))
    out, n = __import__("wamkit.runtime.eval.report", fromlist=["write_report"]).write_report(copy)
    assert n["videos"] == 6 and "foo__" not in out.read_text() and "<h4>foo" not in out.read_text()


def test_a_folder_without_videos_says_how_to_record_them(evaluated, tmp_path):
    bare = shutil.copytree(evaluated, tmp_path / "bare", ignore=shutil.ignore_patterns("videos"))
    assert main(["report", str(bare), "--out", str(tmp_path / "r.html")]) == 0
    text = (tmp_path / "r.html").read_text()
    assert "No videos in this folder" in text and "<video" not in text
    assert json.loads((bare / "eval.json").read_text())  # the folder itself is untouched
