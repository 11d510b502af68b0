"""`kppaf demo`: the README's main job, with and without its results server."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import urllib.error
import urllib.request

import pytest
from web_support import wait_for_url

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def test_demo_models_are_shipped_and_small():
    from kppaf_core.cli.demo import demo_model_path, demo_names

    sizes = [demo_model_path(n).stat().st_size for n in demo_names()]
    assert sum(sizes) <= 20 * 2**20


def test_demo_no_serve_reports_its_table(tmp_path):
    out = tmp_path / "demo"
    result = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "demo", "--no-serve", "--out", str(out),
                             "--frames", "6"], capture_output=True, text=True, env=ENV, timeout=900)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "| object | ADD | ADD-S | 2D | detected % | n |" in result.stdout
    for name in ("demo_box", "demo_can", "demo_bowl"):
        assert re.search(rf"\| {name} \| [\d.]+ \| [\d.]+ \| [\d.]+ \| [\d.]+ \| \d+ \|", result.stdout), result.stdout
    overlays = list((out / "overlays").glob("*.png"))
    assert overlays and (out / "index.html").is_file() and (out / "results.md").is_file()
    # Every overlay it says it wrote is a file of its own (train and test frames share ids: the names
    # carry the split; they overwrote each other before).
    said = int(re.search(r"wrote (\d+) overlay images", result.stdout).group(1))
    assert said == len(overlays) and any("_test_" in p.name for p in overlays)
    # Issue 17 item 8: a progress bar per model while it evaluates (on stderr: frames/s and the time left), and
    # it says which README table its numbers compare with.
    bars = result.stderr.replace("\r", "\n")
    for n, name in enumerate(("demo_box", "demo_can", "demo_bowl"), 1):
        assert re.search(rf"^{name} \(model {n}/3\): 100%\|.*\| (\d+)/\1 \[.* elapsed, ETA .*, +[\d.]+frame/s\]$", bars,
                         re.M), bars
    assert ("These are 6 test frames; the README's table of the demo models (section 'Synthetic data and the demo "
            "models') is of 150, so the numbers differ. To compare with it: kppaf demo --no-serve --frames 150"
            in " ".join(result.stdout.split()))
    assert "kppaf demo --no-serve --frames 150" in (out / "results.md").read_text()
    # A second run reuses the test set it built; one with fewer frames scores only those.
    again = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "demo", "--no-serve", "--out", str(out),
                            "--frames", "3"], capture_output=True, text=True, env=ENV, timeout=900)
    assert again.returncode == 0 and "| demo_box |" in again.stdout
    assert "(3 frames, seed 1000" in again.stdout and "These are 3 test frames" in again.stdout

    def scored(stdout: str) -> int:
        return sum(int(n) for n in re.findall(r"^\| demo_\w+ \|.* \| (\d+) \|$", stdout, re.M))

    assert 0 < scored(again.stdout) < scored(result.stdout)
    assert "synth: 100%|" in again.stderr.replace("\r", "\n") and "3/3" in again.stderr


def test_the_readme_table_and_the_demo_name_the_same_frames():
    """The README's demo table says which command made it; the demo compares with that number of frames."""
    from conftest import REPO

    from kppaf_core.cli.demo import DEMO_TEST_FRAMES, README_TABLE_FRAMES, readme_comparison

    readme = " ".join((REPO / "README.md").read_text().split())
    assert f"from `kppaf demo --no-serve --frames {README_TABLE_FRAMES}`" in readme
    assert f"the default `kppaf demo` scores the first {DEMO_TEST_FRAMES} of these frames" in readme
    assert "compare with that table" in readme_comparison(README_TABLE_FRAMES)
    help_text = subprocess.run([sys.executable, "-m", "kppaf_core.cli", "demo", "--help"], capture_output=True,
                               text=True, env={**ENV, "COLUMNS": "200"}, timeout=120).stdout
    flat = " ".join(help_text.replace("\u2502", " ").split())
    assert f"(--frames {README_TABLE_FRAMES})" in flat and f"(default: {DEMO_TEST_FRAMES})" in flat


def test_demo_serves_its_results_on_localhost_only(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.Popen([sys.executable, "-m", "kppaf_core.cli", "demo", "--out", str(out), "--frames", "3",
                             "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV)
    try:
        url, lines = wait_for_url(proc, r"on (http://127\.0\.0\.1:\d+/)", 600)
        assert url, "".join(lines)
        # The inspection page of the demo's test set with the three demo models.
        page = urllib.request.urlopen(url, timeout=30).read().decode()
        assert "<title>kppaf demo</title>" in page and "/static/app.js" in page
        info = json.loads(urllib.request.urlopen(url + "api/info", timeout=30).read())
        assert [o["name"] for o in info["objects"]] == ["demo_box", "demo_can", "demo_bowl"] and info["has_maps"]
        frames = json.loads(urllib.request.urlopen(url + "api/frames", timeout=30).read())["frames"]
        assert len(frames) == 3
        img = urllib.request.urlopen(url + f"api/frames/{frames[0]['id']}/image", timeout=30).read()
        assert img[:4] == b"\x89PNG"
        overlay = json.loads(urllib.request.urlopen(url + f"api/frames/{frames[0]['id']}/overlay", timeout=60).read())
        assert overlay["prediction"]["ground_truth"] and {m["obj_id"] for m in overlay["maps"]} == {1, 2, 3}
        # Nothing outside the demo's dataset is served.
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(url + "../../etc/passwd", timeout=30)
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(url + "%2e%2e/%2e%2e/etc/passwd", timeout=30)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
