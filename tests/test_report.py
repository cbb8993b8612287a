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
    # the figures the arm game's `reference paper` block declares, in a column named after it
    assert cells[cells.index("difference") + 2] == "paper"
    for label, paper in (("joint − speech, last window", "+10"), ("joint − gesture, last window", "+13"),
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
    assert [(r["condition"], r["seed"]) for r in runs_meta] == [(c, s) for c in ("joint", "speech", "gesture")
                                                                for s in (0, 1)]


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


# ------------------------------------------------------------------ a sweep folder
SWEEP = ["--set", "channel.speech.error=0.0,0.5", "--set", "channel.gesture.error=0.1,0.4", "--seeds", 3,
         "--conditions", "joint,speech,gesture", "--dialogues", 200, "--window", 50, "--backend", "interp"]


@pytest.fixture(scope="module")
def sweep_run(tmp_path_factory):
    """A 2 × 2 sweep of the arm game's channel errors, joint and each channel alone, with its report."""
    d = tmp_path_factory.mktemp("report") / "sweep"
    p = rdsl("sweep", ARM, *SWEEP, "--jobs", 2, "--out", d)
    assert p.returncode == 0, p.stderr
    p = rdsl("report", d, "--json")
    assert p.returncode == 0, p.stderr
    return d, json.loads(p.stdout)


def _pngs(d: Path) -> list[bytes]:
    return [base64.b64decode(src.split(",", 1)[1]) for src in parse(d / "report.html").images]


def test_a_sweep_folder_is_a_sweep(sweep_run):
    from rdsl.faces.report import kind_of

    d, doc = sweep_run
    assert kind_of(d) == "sweep"
    assert doc == {"report": str(d / "report.html"), "images": 3}  # the means, joint − speech, joint − gesture
    html = (d / "report.html").read_text()
    assert 'data-kind="sweep"' in html and "Sweep: arm_imitation" in html
    page = parse(d / "report.html")
    assert page.external == [] and "http://" not in html and "https://" not in html
    for png in _pngs(d):
        w, h = check_png(png)
        assert w > 300 and h > 200


def test_the_sweep_report_has_every_cell_per_condition(sweep_run):
    d, _ = sweep_run
    cells = parse(d / "report.html").cells
    doc = json.loads((d / "results.json").read_text())
    i = cells.index("beliefs from joint")
    assert cells[i - 2: i + 3] == ["channel.speech.error", "channel.gesture.error", "beliefs from joint",
                                   "beliefs from speech", "beliefs from gesture"]
    table = cells[i + 3: i + 3 + 4 * 5]  # four cells, in grid order: speech error, then gesture error
    by = {(r["set"]["channel.speech.error"], r["set"]["channel.gesture.error"], r["condition"]): r
          for r in doc["results"]}
    for k, (s, g) in enumerate((("0.0", "0.1"), ("0.0", "0.4"), ("0.5", "0.1"), ("0.5", "0.4"))):
        row = table[5 * k: 5 * k + 5]
        assert row[:2] == [s, g]
        for c, cell in zip(("joint", "speech", "gesture"), row[2:]):
            r = by[(s, g, c)]
            assert cell == f"{r['last_mean']:.2f} [{r['last_ci95'][0]:.2f}, {r['last_ci95'][1]:.2f}]"
    # the ranked details: all twelve cells × conditions
    assert sum(c in ("joint", "speech", "gesture") for c in cells) == 12


def test_the_sweep_report_pairs_joint_with_each_channel_by_seed(sweep_run):
    """The differences table, recomputed from runs.jsonl: paired by seed, ✱ where the CI excludes zero."""
    from rdsl.runtime.experiment import ci95

    d, _ = sweep_run
    cells = parse(d / "report.html").cells
    last = {}
    for line in (d / "runs.jsonl").read_text().splitlines():
        x = json.loads(line)
        key = (x["set"]["channel.speech.error"], x["set"]["channel.gesture.error"], x["condition"], x["seed"])
        last[key] = x["last_mean"]
    i = cells.index("joint ahead of every other")
    assert cells[i - 2: i] == ["joint − speech", "joint − gesture"]
    rows = [cells[i + 1 + 5 * k: i + 6 + 5 * k] for k in range(4)]
    marked = 0
    for row in rows:
        s, g = row[:2]
        sig = []
        for c, cell in zip(("speech", "gesture"), row[2:4]):
            m, lo, hi = ci95(np.array([last[(s, g, "joint", k)] - last[(s, g, c, k)] for k in range(3)]))
            text = f"{m:+.2f} [{lo:+.2f}, {hi:+.2f}]"
            sig.append(lo > 0 or hi < 0)
            assert cell == text + (" ✱" if sig[-1] else ""), (s, g, c)
            marked += sig[-1]
        ahead = all(sig) and all(float(cell.split()[0]) > 0 for cell in row[2:4])
        assert row[4] == ("yes" if ahead else "no")
    assert marked > 0, "no cell's interval excludes zero: the marking is not tested"


def test_the_sweep_heatmaps_are_the_sweeps_own(sweep_run):
    """The report draws the folder's heatmap files again, to the byte; their cells are the paired differences."""
    from rdsl.runtime import sweep as S

    d, _ = sweep_run
    pngs = _pngs(d)
    assert pngs[1] == (d / "heatmap_joint_minus_speech.png").read_bytes()
    assert pngs[2] == (d / "heatmap_joint_minus_gesture.png").read_bytes()
    assert pngs[1] != pngs[2] and pngs[0] not in pngs[1:]
    doc = json.loads((d / "results.json").read_text())
    diffs = {(x["set"]["channel.speech.error"], x["set"]["channel.gesture.error"]): x
             for x in doc["differences"] if x["versus"] == "gesture"}
    got = S.heatmap_grid(doc, lambda key: diffs[key]["mean"])
    (rname, rvals), (cname, cvals), panels = got
    assert (rname, rvals, cname, cvals) == ("channel.speech.error", ["0.0", "0.5"],
                                            "channel.gesture.error", ["0.1", "0.4"])
    assert panels == [("", [[diffs[(s, g)]["mean"] for g in cvals] for s in rvals])]


def test_a_version_1_sweep_folder_reads_as_one_without_set(sweep_run, tmp_path):
    """A results.json from before --set (version 1: no sets, parameters, axes or differences; rows without "set")
    gives the same tables of cells and differences."""
    from rdsl.runtime import sweep as S

    d, _ = sweep_run
    doc = json.loads((d / "results.json").read_text())
    old = {k: v for k, v in doc.items() if k not in ("sets", "parameters", "axes", "differences")}
    old["version"] = 1
    # as version 1 would say it: the channel errors were a grid of their own
    old["grid"] = {"channel.speech.error": doc["sets"]["channel.speech.error"],
                   "channel.gesture.error": doc["sets"]["channel.gesture.error"]}
    old["results"] = [{**{k: v for k, v in r.items() if k != "set"}, "combination": r["set"]} for r in doc["results"]]
    for f in old["failures"]:
        f.pop("set", None)
    (tmp_path / "results.json").write_text(json.dumps(old))
    p = rdsl("report", tmp_path)
    assert p.returncode == 0, p.stderr
    new_cells, old_cells = parse(d / "report.html").cells, parse(tmp_path / "report.html").cells
    # everything up to the table of --set numbers, which version 1 did not have
    assert old_cells[: old_cells.index("setting")] == new_cells[: new_cells.index("name")]
    assert len(_pngs(tmp_path)) == 3 and S.differences(old["results"], old["conditions"])


@pytest.mark.parametrize("change, message", [
    (lambda doc: doc.update(version=3), "version 3 of the sweep format; this rdsl reads versions 1 and 2"),
    (lambda doc: doc.pop("version"), "version None of the sweep format"),
    (lambda doc: doc["results"][0].pop("last_mean"), "damaged results (KeyError: 'last_mean')"),
    (lambda doc: doc.update(results=7), "damaged results (TypeError"),
    (lambda doc: doc.pop("grid"), "damaged results (KeyError: 'grid')"),
])
def test_a_damaged_or_unknown_sweep_file_is_a_clear_error(sweep_run, tmp_path, change, message):
    from rdsl.faces.report import ReportError, build

    doc = json.loads((sweep_run[0] / "results.json").read_text())
    change(doc)
    (tmp_path / "results.json").write_text(json.dumps(doc))
    with pytest.raises(ReportError) as e:
        build(tmp_path)
    assert str(e.value).startswith(f"{tmp_path / 'results.json'}: ") and message in str(e.value)


def test_a_damaged_sweep_file_fails_the_command_without_a_traceback(sweep_run, tmp_path):
    doc = json.loads((sweep_run[0] / "results.json").read_text())
    doc["version"] = 99
    (tmp_path / "results.json").write_text(json.dumps(doc))
    p = rdsl("report", tmp_path)
    assert p.returncode == 1 and "Traceback" not in p.stderr
    assert f"rdsl: {tmp_path / 'results.json'}: version 99 of the sweep format" in p.stderr


def test_the_sweep_report_escapes_what_the_file_says(sweep_run, tmp_path):
    doc = json.loads((sweep_run[0] / "results.json").read_text())
    doc["game"] = "<b>bold</b>"
    doc["parameters"]["channel.speech.error"]["what"] = "<script>alert(1)</script>"
    (tmp_path / "results.json").write_text(json.dumps(doc))
    p = rdsl("report", tmp_path)
    assert p.returncode == 0, p.stderr
    html = (tmp_path / "report.html").read_text()
    assert "<b>bold</b>" not in html and "&lt;b&gt;bold&lt;/b&gt;" in html
    assert "<script>alert" not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in html


def test_a_sweep_of_joint_alone_has_no_differences(sweep_run, tmp_path):
    """As the grid-only sweep of docs/runtime.md: the means, a note, and no difference heatmap."""
    doc = json.loads((sweep_run[0] / "results.json").read_text())
    doc["conditions"] = ["joint"]
    doc["results"] = [r for r in doc["results"] if r["condition"] == "joint"]
    doc["differences"] = []
    (tmp_path / "results.json").write_text(json.dumps(doc))
    p = rdsl("report", tmp_path, "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["images"] == 1
    html = (tmp_path / "report.html").read_text()
    assert "No differences: the conditions do not include joint beliefs and another condition." in html
    assert "joint ahead of every other" not in html


def test_the_sweep_report_loads_in_headless_chromium(sweep_run, tmp_path):
    exe = chromium()
    if exe is None:
        pytest.skip("chromium not found (neither on PATH nor /usr/bin/chromium): `apt-get install chromium`")
    d, doc = sweep_run
    dom = browser(exe, tmp_path / "profile", "--virtual-time-budget=10000", "--dump-dom",
                  (d / "report.html").resolve().as_uri())
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert f'data-images-total="{doc["images"]}"' in dom.stdout
    assert f'data-images-loaded="{doc["images"]}"' in dom.stdout


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory):
    """A tiny evaluation of a trained policy and chance over two speech errors, with its report."""
    from rdsl.cli import main

    base = tmp_path_factory.mktemp("evaluation")
    assert main(["train", str(ARM), "--dialogues", "200", "--out", str(base / "joint"), "--json"]) == 0
    out = base / "eval"
    assert main(["evaluate", str(ARM), "--policy", str(base / "joint" / "policy.npz"), "--random", "--dialogues", "20",
                 "--seeds", "2", "--set", "channel.speech.error=0.1,0.4", "--backend", "interp", "--out", str(out),
                 "--json"]) == 0
    p = rdsl("report", out, "--json")
    assert p.returncode == 0, p.stderr
    return out, (out / "report.html").read_text()


def test_an_evaluation_folder_reports_its_policies_differences_and_robustness(evaluation):
    from rdsl.faces.report import build, kind_of

    out, html = evaluation
    assert kind_of(out) == "evaluation"
    doc = json.loads((out / "evaluation.json").read_text())
    page = build(out)
    titles = [t["title"] for t in page.tables]
    assert titles == ["Policies: channel.speech.error = 0.1", "Policies: channel.speech.error = 0.4",
                      "Mean reward by channel.speech.error"]
    first = page.tables[0]["rows"]
    assert [r[0] for r in first] == ["joint", "random", "joint - random"]
    joint = doc["cells"][0]["results"]["joint"]["reward"]
    assert first[0][2] == f"{joint['mean']:.1f} [{joint['ci95'][0]:.1f}, {joint['ci95'][1]:.1f}]"
    assert [p.title for p in page.pictures] == ["Robustness"]
    assert page.pictures[0].png == (out / "robustness.png").read_bytes()
    assert "Evaluation: arm_imitation" in html and "joint - random" in html


def test_a_damaged_evaluation_is_named(evaluation, tmp_path):
    from rdsl.faces.report import ReportError, build

    out, _ = evaluation
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    doc = json.loads((bad / "evaluation.json").read_text())
    del doc["cells"][0]["results"]
    (bad / "evaluation.json").write_text(json.dumps(doc))
    with pytest.raises(ReportError, match=r"evaluation.json: damaged evaluation"):
        build(bad)
    doc["version"] = 7
    (bad / "evaluation.json").write_text(json.dumps(doc))
    with pytest.raises(ReportError, match="evaluation format version 7 is not 1"):
        build(bad)
