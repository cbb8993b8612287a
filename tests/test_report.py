"""`rdsl report DIR`: one self-contained HTML page whose pictures are valid PNGs and load in a real browser."""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from runtime_helpers import ARM, ROOT

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def rdsl(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rdsl.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A tiny experiment and a tiny training run, each with its report."""
    base = tmp_path_factory.mktemp("report")
    exp, tr = base / "experiment", base / "train"
    p = rdsl("experiment", ARM, "--dialogues", 200, "--seeds", 2, "--window", 50, "--jobs", 1, "--out", exp, "--json")
    assert p.returncode == 0, p.stderr
    p = rdsl("train", ARM, "--dialogues", 300, "--window", 50, "--seed", 0, "--out", tr, "--json")
    assert p.returncode == 0, p.stderr
    reports = {}
    for name, d in (("experiment", exp), ("train", tr)):
        p = rdsl("report", d, "--json")
        assert p.returncode == 0, p.stderr
        reports[name] = (d, json.loads(p.stdout))
    return reports


class Page(HTMLParser):
    """The images, the tables' cells, and any reference to something outside the page."""

    def __init__(self):
        super().__init__()
        self.images: list[str] = []
        self.cells: list[str] = []
        self.external: list[str] = []
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a.get("src") or "")
        for key in ("src", "href"):
            v = a.get(key)
            if v and tag != "img" and not v.startswith(("data:", "#")):
                self.external.append(v)
        if tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.cells.append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def parse(path: Path) -> Page:
    page = Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def check_png(data: bytes) -> tuple[int, int]:
    from PIL import Image

    assert data[:8] == PNG_SIGNATURE
    with Image.open(io.BytesIO(data)) as im:
        im.verify()
    with Image.open(io.BytesIO(data)) as im:
        im.load()
        return im.size


def test_report_json_and_files(runs):
    for name, (d, doc) in runs.items():
        assert set(doc) == {"report", "images"}
        assert Path(doc["report"]) == d / "report.html" and (d / "report.html").is_file()
        assert doc["images"] == (5 if name == "experiment" else 3)  # curves, heatmap(s), visits


def test_every_image_is_an_embedded_png_and_nothing_is_external(runs):
    for name, (d, doc) in runs.items():
        page = parse(d / "report.html")
        assert len(page.images) == doc["images"], name
        for src in page.images:
            assert src.startswith("data:image/png;base64,"), src[:40]
            w, h = check_png(base64.b64decode(src.split(",", 1)[1], validate=True))
            assert w > 300 and h > 200
        assert page.external == [], page.external
        assert "http://" not in (d / "report.html").read_text() and "https://" not in (d / "report.html").read_text()


def test_experiment_tables_hold_the_conditions_and_the_papers_figures(runs):
    d, _ = runs["experiment"]
    cells = parse(d / "report.html").cells
    results = json.loads((d / "results.json").read_text())
    for c, info in results["conditions"].items():
        assert c in cells
        assert f"{info['last_mean']:.2f} [{info['last_ci95'][0]:.2f}, {info['last_ci95'][1]:.2f}]" in cells
    for label, paper in (("joint − speech, last window", "+10.0"), ("joint − gesture, last window", "+13.0"),
                         ("joint, last − first window", "+9.4")):
        i = cells.index(label)
        assert cells[i + 2] == paper
    # the paper's order, not the JSON's alphabetical one
    assert [c for c in cells if c in ("joint", "speech", "gesture")][:3] == ["joint", "speech", "gesture"]


def test_train_tables_hold_the_summary(runs):
    d, _ = runs["train"]
    cells = parse(d / "report.html").cells
    summary = json.loads((d / "summary.json").read_text())
    assert "joint" in cells and f"{summary['last_mean']:.2f}" in cells and f"{summary['learned_states']:,}" in cells


def test_usage_counts_the_last_window_and_every_turn(runs):
    """policy_usage.npz: acts chosen per form in the last window, only allowed ones; visits add up to all turns."""
    from runtime_helpers import game

    g = game("arm")
    d, _ = runs["train"]
    with np.load(d / "policy_usage.npz", allow_pickle=False) as z:
        acts, visits, hist, mask = z["acts"], z["form_visits"], z["state_visits_hist"], z["mask"]
        meta = json.loads(str(z["meta"]))
    turns = np.loadtxt(d / "curve.csv", delimiter=",", skiprows=1, usecols=2)
    assert acts.shape == (1, *g.mask.shape) and (mask == g.mask).all()
    assert not acts[0][~g.mask].any(), "a masked act was counted"
    assert acts.sum() == turns[-50:].sum() and visits.sum() == turns.sum()
    assert hist.sum() > 0 and meta["window"] == 50 and meta["forms"] == list(g.form_names)
    e, _ = runs["experiment"]
    with np.load(e / "policy_usage.npz", allow_pickle=False) as z:
        assert z["acts"].shape == (6, *g.mask.shape)
        runs_meta = json.loads(str(z["meta"]))["runs"]
    assert [(r["condition"], r["seed"]) for r in runs_meta] == [(c, s) for c in ("joint", "speech", "gesture") for s in (0, 1)]


def test_the_same_folder_gives_the_same_page(runs, tmp_path):
    d, doc = runs["train"]
    again = tmp_path / "again.html"
    p = rdsl("report", d, "-o", again)
    assert p.returncode == 0, p.stderr
    assert str(again) in p.stdout
    assert again.read_bytes() == Path(doc["report"]).read_bytes()


def test_a_folder_without_results_is_a_clear_error(tmp_path):
    p = rdsl("report", tmp_path, "--json")
    assert p.returncode == 1 and "Traceback" not in p.stderr
    assert str(tmp_path) in p.stderr and "no results" in p.stderr
    p = rdsl("report", tmp_path / "missing")
    assert p.returncode == 1 and f"{tmp_path / 'missing'}: no such folder" in p.stderr
    (tmp_path / "results.json").write_text("{not json")
    p = rdsl("report", tmp_path)
    assert p.returncode == 1 and str(tmp_path / "results.json") in p.stderr and "Traceback" not in p.stderr


# ------------------------------------------------------------------ a real browser
def chromium() -> str | None:
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return "/usr/bin/chromium" if os.access("/usr/bin/chromium", os.X_OK) else None


def browser(exe: str, profile: Path, *args: str) -> subprocess.CompletedProcess:
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--disable-dev-shm-usage", f"--user-data-dir={profile}"]
    return subprocess.run([exe, *flags, *args], capture_output=True, text=True, timeout=60)


def test_the_report_loads_in_headless_chromium(runs, tmp_path):
    exe = chromium()
    if exe is None:
        pytest.skip("chromium not found (neither on PATH nor /usr/bin/chromium): `apt-get install chromium`, "
                    "as .ci/run does, to render the report in a real browser")
    from PIL import Image

    for name, (d, doc) in runs.items():
        url = (d / "report.html").resolve().as_uri()
        dom = browser(exe, tmp_path / f"profile-{name}", "--virtual-time-budget=10000", "--dump-dom", url)
        assert dom.returncode == 0, dom.stderr[-2000:]
        n = doc["images"]
        assert f'data-images-total="{n}"' in dom.stdout, dom.stdout[:500]
        assert f'data-images-loaded="{n}"' in dom.stdout, "some pictures did not load in the browser"

        shot = tmp_path / f"{name}.png"
        r = browser(exe, tmp_path / f"profile-{name}-shot", f"--screenshot={shot}", "--window-size=1200,2000",
                    "--hide-scrollbars", url)
        assert r.returncode == 0 and shot.is_file(), r.stderr[-2000:]
        with Image.open(shot) as im:
            assert im.size == (1200, 2000)
            colours = im.convert("RGB").getcolors(maxcolors=1 << 20)
        assert colours is not None and len(colours) > 50, "the screenshot is blank"
        # the pictures are drawn: some of the screenshot is neither white nor grey text
        assert sum(c for c, rgb in colours if max(rgb) - min(rgb) > 60) > 5000


def test_a_resumed_run_writes_the_same_usage(tmp_path):
    """The trace travels in the checkpoint, so an interrupted and resumed run writes the same policy_usage.npz."""
    from rdsl.runtime import train as T
    from rdsl.runtime.agent import Settings
    from runtime_helpers import game

    g = game("arm")
    settings = Settings.from_game(g, dialogues=120)
    whole = T.train(g, settings, seed=4)
    T.write_outputs(tmp_path / "whole", g, whole, 30)
    calls = []
    stopped = T.train(g, settings, seed=4, should_stop=lambda: len(calls) >= 70 or calls.append(1) is not None)
    assert len(stopped.rewards) == 70
    T.save_checkpoint(tmp_path / "checkpoint.npz", g, stopped, window=30)
    resumed = T.train(g, settings, seed=4, resume=T.load_checkpoint(tmp_path / "checkpoint.npz", g))
    T.write_outputs(tmp_path / "resumed", g, resumed, 30)
    for name in ("policy_usage.npz", "policy.npz", "curve.csv"):
        assert (tmp_path / "whole" / name).read_bytes() == (tmp_path / "resumed" / name).read_bytes(), name
