"""`rdsl report DIR`: one self-contained HTML page of a run's tables and pictures.

DIR is the `--out` folder of `rdsl sweep` (results.json in the rdsl-sweep format), of `rdsl evaluate`
(evaluation.json, robustness.png), of `rdsl experiment` (results.json, learning_curves.png and, from runs
that recorded it, policy_usage.npz) or of `rdsl train` (summary.json, curve.csv, policy_usage.npz). Each kind
of folder is one page function registered with `@kind` (its name, how to recognise its folder, what it holds);
`kind_of` tries them in the order they are registered. The pictures are embedded as base64 data URIs and the page loads
nothing else, so it can be mailed or archived as one file. The same folder always gives the same bytes.
"""

from __future__ import annotations

import base64
import csv
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rdsl.errors import RdslUserError
from rdsl.faces import pictures

EXIT_OK, EXIT_ERROR = 0, 1
USAGE_FILE = "policy_usage.npz"
# the labels of the differences of a results.json written before differences named their conditions
DIFFERENCES = {"joint_minus_speech": "joint − speech, last window",
               "joint_minus_gesture": "joint − gesture, last window",
               "joint_last_minus_first": "joint, last − first window"}


class ReportError(RdslUserError):
    """A folder or file the report cannot use; the message names it."""


@dataclass
class Picture:
    title: str
    png: bytes
    caption: str = ""

    @property
    def uri(self) -> str:
        return "data:image/png;base64," + base64.b64encode(self.png).decode("ascii")

    @property
    def size(self) -> tuple[int, int]:
        return int.from_bytes(self.png[16:20], "big"), int.from_bytes(self.png[20:24], "big")


@dataclass
class Page:
    kind: str  # the name of its kind: "sweep", "experiment" or "train"
    title: str
    subtitle: str
    tables: list[dict] = field(default_factory=list)  # {"title", "head": [...], "rows": [[...]], "note", "numeric"}
    pictures: list[Picture] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    details: list[dict] = field(default_factory=list)  # tables shown after the pictures


# ------------------------------------------------------------------ reading
def _json(path: Path) -> dict:
    """A run's JSON document. When it records the hashes of the files written before it ("files"), they
    must be those files: otherwise the folder holds parts of two runs (a write that died part-way)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise ReportError(f"{path}: cannot read it ({e})") from None
    except json.JSONDecodeError as e:
        raise ReportError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(doc, dict):
        raise ReportError(f"{path}: not a JSON object")
    recorded = doc.get("files")
    if isinstance(recorded, dict):
        from rdsl.compiler.game import mixed_files

        mixed = mixed_files(path.parent, recorded)
        if mixed:
            raise ReportError(f"{path.parent}: {', '.join(mixed)} {'is' if len(mixed) == 1 else 'are'} not the "
                              f"file{'s' if len(mixed) > 1 else ''} {path.name} was written with: the folder holds "
                              "parts of two runs (a write that stopped part-way?); run it again")
    return doc


@dataclass(frozen=True)
class Kind:
    name: str
    detect: Callable[[Path], bool]  # whether a folder holds this kind's results (cheap; never raises)
    page: Callable[[Path], Page]
    what: str  # what the folder holds, for the message when it holds no kind's: "rdsl train (summary.json …)"


KINDS: list[Kind] = []  # tried in the order registered: a more particular kind first


def kind(name: str, detect: Callable[[Path], bool], what: str):
    """Register a page function for the folders `detect` recognises: adding a kind of folder is one function."""
    def register(page: Callable[[Path], Page]) -> Callable[[Path], Page]:
        KINDS.append(Kind(name, detect, page, what))
        return page
    return register


def kind_of(folder: Path) -> str | None:
    """The name of the first kind whose results the folder holds ('sweep', 'experiment', 'train'), or None."""
    for k in KINDS:
        if k.detect(folder):
            return k.name
    return None


def _format_of(path: Path) -> str | None:
    """The "format" a JSON file declares, or None (no file, not JSON, no format)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return None
    return doc.get("format") if isinstance(doc, dict) and isinstance(doc.get("format"), str) else None


def _usage(folder: Path, name: str = USAGE_FILE) -> dict | None:
    path = folder / name
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            out: dict[str, Any] = {k: np.array(z[k])
                                   for k in ("acts", "form_visits", "form_states", "state_visits_hist", "mask")}
            out["meta"] = json.loads(str(z["meta"]))  # a dict beside the arrays
    except Exception as e:
        raise ReportError(f"{path}: not a readable usage file ({type(e).__name__}: {e})") from None
    if out["meta"].get("format") != "rdsl-usage":
        raise ReportError(f"{path}: not an rdsl usage file")
    return out


def _curve(path: Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        return (np.array([float(r["reward"]) for r in rows]), np.array([int(r["turns"]) for r in rows]))
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise ReportError(f"{path}: not a training curve ({type(e).__name__}: {e})") from None


# ------------------------------------------------------------------ pages
def _ci(mean: float, ci: list[float], signed: bool = False) -> str:
    f = "{:+.2f}" if signed else "{:.2f}"
    return f"{f.format(mean)} [{f.format(ci[0])}, {f.format(ci[1])}]"


def _ordered(names, order=()) -> list:
    """In the run's own order (its condition_list), then, for files from before it was recorded, joint,
    speech, gesture and their differences, then any others as they come."""
    rank = {c: i for i, c in enumerate(dict.fromkeys((*order, "joint", "speech", "gesture", *DIFFERENCES)))}
    return sorted(names, key=lambda c: rank.get(c, len(rank)))


def _difference_order(diffs: dict, order: list) -> list[str]:
    """Differences between conditions in the run's order of conditions, then each last − first."""
    rank = {c: i for i, c in enumerate(order)}

    def key(k: str):
        d = diffs[k]
        if not isinstance(d.get("conditions"), list):
            return (2, _ordered(diffs).index(k), 0)
        a, b = (rank.get(c, len(rank)) for c in d["conditions"])
        return (int(list(d.get("windows", ())) == ["last", "first"]), a, b)

    return sorted(diffs, key=key)


def _difference_label(k: str, d: dict) -> str:
    if not isinstance(d.get("conditions"), list):
        return DIFFERENCES.get(k, k)
    a, b = d["conditions"]
    return f"{a}, last − first window" if list(d.get("windows", ())) == ["last", "first"] else f"{a} − {b}, last window"


def _figure(x) -> str:
    return f"{float(x):+g}"


def _differences_table(res: dict) -> dict | None:
    """The paired differences with a column per reference that gives a figure for one of them (the game's
    `reference` blocks); a results.json from before them has the paper's figures under "paper"."""
    diffs = res.get("differences") or {}
    order = _difference_order(diffs, [c for c in res.get("condition_list") or res["conditions"] if isinstance(c, str)])
    if not order:
        return None
    figures = {k: {r["name"]: r for r in diffs[k].get("references") or ()} for k in order}
    declared = list(res.get("references") or ())
    if not any(figures.values()):  # a results.json from before references: the paper's figures, if any
        figures = {k: {"the paper": {"figure": diffs[k]["paper"]}} if diffs[k].get("paper") is not None else {}
                   for k in order}
        declared = [{"name": "the paper"}]
    given = {name for f in figures.values() for name in f}
    columns = [r for r in declared if r["name"] in given]
    columns += [{"name": n} for n in sorted(given - {r["name"] for r in columns})]
    rows = [[_difference_label(k, diffs[k]), _ci(diffs[k]["mean"], diffs[k]["ci95"], signed=True)]
            + [_figure(figures[k][r["name"]]["figure"]) if r["name"] in figures[k] else "—" for r in columns]
            for k in order]
    notes = []
    for r in (r for r in columns if r.get("source")):
        said = [f"{_difference_label(k, diffs[k])}: {figures[k][r['name']]['note']}" for k in order
                if figures[k].get(r["name"], {}).get("note")]
        notes.append(f"{r['name']}: {r['source']}" + (f" ({'; '.join(said)})" if said else "") + ".")
    title = "Differences (paired by seed)" + (" beside the published figures" if columns else "")
    return {"title": title, "head": ["difference", "ours", *(r["name"] for r in columns)],
            "numeric": list(range(1, 2 + len(columns))), "rows": rows, "note": " ".join(notes)}


def _settings_table(settings: dict) -> dict:
    return {"title": "Learning settings", "head": ["setting", "value"], "numeric": [1],
            "rows": [[k, f"{v:,}" if isinstance(v, int) else str(v)] for k, v in sorted(settings.items())]}


def _usage_parts(page: Page, usage: dict | None, groups: dict[str, list[int]], what: str, agent: str = "") -> None:
    """The heatmaps (one per group of runs), the visits picture and the per-form table (of one agent of a
    hierarchy, when `agent` names it)."""
    if usage is None:
        page.notes.append(f"No {USAGE_FILE} in this folder (a run from before it was recorded): "
                          "no policy heatmap and no visited states.")
        return
    meta = usage["meta"]
    forms, acts = meta["forms"], meta["system_acts"]
    for name, runs in groups.items():
        counts = usage["acts"][runs].sum(axis=0)
        label = f" — {name}" if len(groups) > 1 else ""
        label = f" — {agent}{label.replace(' — ', ', ')}" if agent else label
        first = min(meta["runs"][i]["from_dialogue"] for i in runs)
        span = f"dialogues {first + 1:,}–{meta['dialogues']:,}"
        page.pictures.append(Picture(
            f"Learned policy{label}",
            pictures.policy_heatmap(counts, usage["mask"], forms, acts,
                                    f"Share of each act in each form, {span}{label}"),
            f"The share (%) of the robot's turns in each form that took each act, over the last window ({span}, "
            f"exploration included{', ' + what if what else ''}). Grey: the form does not allow the act, or the "
            "window never reached the form."))
    form_visits = {name: usage["form_visits"][runs].mean(axis=0) for name, runs in groups.items()}
    hists = {name: usage["state_visits_hist"][runs].mean(axis=0) for name, runs in groups.items()}
    page.pictures.append(Picture(
        f"Visited states{' — ' + agent if agent else ''}",
        pictures.visits(form_visits, hists, forms, f"Where the runs went{' in ' + agent if agent else ''}"),
        "Left: the robot's turns in each form over the whole run. Right: how many states were visited how often "
        f"(bins of powers of two){'; means over a condition’s seeds' if what else ''}."))
    names = list(groups)
    head = ["form"] + [f"turns ({n})" for n in names] + [f"states ({n})" for n in names]
    rows = []
    for i, f in enumerate(forms):
        row = [f] + [f"{usage['form_visits'][groups[n]][:, i].mean():,.0f}" for n in names]
        row += [f"{usage['form_states'][groups[n]][:, i].mean():,.0f}" for n in names]
        rows.append(row)
    page.details.append({"title": f"Visits per form{' — ' + agent if agent else ''}", "head": head, "rows": rows,
                         "numeric": list(range(1, len(head))),
                        "note": "Robot turns taken in each form, and distinct states of the form visited, over the "
                                "whole run" + (" (mean per seed)" if what else "") + "."})


@kind("sweep", lambda folder: _format_of(folder / "results.json") == "rdsl-sweep", "rdsl sweep (results.json)")
def sweep_page(folder: Path) -> Page:
    """The grid as tables (every cell's last-window mean per condition; joint minus each single channel,
    paired by seed) and heatmaps (the means; each difference, its cells boxed where the CI excludes zero)."""
    from rdsl.runtime import sweep as S

    path = folder / "results.json"
    doc = _json(path)
    version = doc.get("version")
    if version not in S.VERSIONS:
        raise ReportError(f"{path}: version {version!r} of the sweep format; this rdsl reads versions "
                          + " and ".join(map(str, S.VERSIONS)))
    try:
        return _sweep_page(doc, S)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
        raise ReportError(f"{path}: damaged results ({type(e).__name__}: {e})") from None


def _sweep_page(doc: dict, S) -> Page:
    conditions = [str(c) for c in doc["conditions"]]
    names = S.axis_names(doc)
    values = {**doc["grid"], **(doc.get("sets") or {})}
    varying = [n for n, _ in S.axes(doc)]
    rows = doc["results"]
    for r in rows:  # a row of version 1 has no --set values
        r.setdefault("set", {})
    w = int(doc["window"])
    cells: dict[tuple, dict[str, dict]] = {}
    for r in rows:
        cells.setdefault(S.cell_key(r), {})[r["condition"]] = r
    dialogues = f"{int(doc['dialogues']):,}" if doc["dialogues"] is not None else "the grid's"
    shape = " × ".join(f"{n} ({len(values[n])} values)" for n in varying) or "one cell"
    fixed = [f"{n} = {S.shown(values[n][0])}" for n in names if n not in varying]
    page = Page("sweep", f"Sweep: {doc.get('game', 'a game')}",
                f"{dialogues} training dialogues × {int(doc['seeds'])} seeds per cell and condition; windows of "
                f"{w:,}; {len(cells)} cell{'s' if len(cells) != 1 else ''}: {shape}"
                + (f" ({', '.join(fixed)})" if fixed else "")
                + "; mean [95% confidence interval of the mean over seeds]")
    if not doc["complete"]:
        page.notes.append(f"Incomplete: {int(doc['finished'])} of {int(doc['tasks'])} runs finished"
                          + (" (interrupted)" if doc.get("interrupted") else "")
                          + f", {len(doc['failures'])} failed; the means are over the seeds that finished.")

    def cell_values(r: dict) -> list[str]:
        return [S.shown(S.cell_value(r, n)) for n in names]

    def last(r: dict | None) -> str:
        if r is None or r["last_mean"] is None:
            return "failed" if r is not None else "—"
        return _ci(r["last_mean"], r["last_ci95"])

    page.tables.append({
        "title": f"Last-window mean reward in every cell (last {w:,} dialogues)",
        "head": [*names, *(f"beliefs from {c}" for c in conditions)],
        "numeric": list(range(len(names), len(names) + len(conditions))),
        "rows": [cell_values(next(iter(by.values()))) + [last(by.get(c)) for c in conditions] for by in cells.values()],
        "note": "In grid order: the learning settings (--grid), then the game's numbers (--set)."})
    diffs = doc.get("differences")
    if diffs is None:  # version 1 did not keep them
        diffs = S.differences(rows, conditions)
    others = [c for c in conditions if c != "joint"]
    if diffs:
        by_cell: dict[tuple, dict[str, dict]] = {}
        for d in diffs:
            d.setdefault("set", {})
            by_cell.setdefault(S.cell_key(d), {})[d["versus"]] = d

        def shown_diff(d: dict | None) -> str:
            if d is None or d["mean"] is None:
                return "—"
            return _ci(d["mean"], d["ci95"], signed=True) + (" ✱" if d["excludes_zero"] else "")

        def ahead(by: dict) -> str:
            ds = [d for d in (by.get(c) for c in others) if d is not None and d["mean"] is not None]
            if len(ds) < len(others):
                return "—"
            return "yes" if all(d["excludes_zero"] and d["mean"] > 0 for d in ds) else "no"

        page.tables.append({
            "title": "Joint beliefs minus each single channel, last window, paired by seed",
            "head": [*names, *(f"joint − {c}" for c in others), "joint ahead of every other"],
            "numeric": list(range(len(names), len(names) + len(others))),
            "rows": [cell_values(next(iter(by.values()))) + [shown_diff(by.get(c)) for c in others] + [ahead(by)]
                     for by in by_cell.values()],
            "note": "✱: the 95% confidence interval of the paired difference excludes zero (from two seeds on). "
                    "“Joint ahead of every other”: every difference of the cell is positive with such an interval."})
    elif "joint" not in conditions or not others:
        page.notes.append("No differences: the conditions do not include joint beliefs and another condition.")
    if not varying:
        page.notes.append("No heatmap: no axis of the grid has more than one value.")
    else:
        means = S.means_png(doc)
        if means is None:
            page.notes.append("No heatmap of the means: more than two axes of the grid vary; "
                              "the tables have every cell.")
        else:
            page.pictures.append(Picture(
                "Last-window mean reward", means,
                f"The mean reward of the last {w:,} training dialogues in each cell, over its seeds, with its 95% "
                "confidence interval; one panel per condition, on one colour scale."))
        for c in others if "joint" in conditions else []:
            png = S.heatmap_png(doc, c)
            if png is None:
                page.notes.append(f"No heatmap of joint − {c}: the grid has more than {S.MAX_PANELS} panels "
                                  "of its first two axes; the tables have every cell.")
                continue
            page.pictures.append(Picture(
                f"Joint − {c}", png,
                f"In each cell, the difference joint minus {c} of the last-window mean reward, paired by seed over "
                "the seeds both finished, with its 95% confidence interval. Blue: joint beliefs ahead; red: behind. "
                "A boxed cell in bold: the interval excludes zero."))

    ranked = sorted(rows, key=lambda r: (r["rank"] is None, r["rank"] or 0))

    def seeds(r: dict) -> str:
        return f"{r['seeds_done']}" + (f" ({r['seeds_failed']} failed)" if r["seeds_failed"] else "")

    page.details.append({
        "title": "Every cell and condition, best last window first",
        "head": ["#", *names, "beliefs from", "seeds", f"first {w:,}", f"last {w:,}", "robot turns"],
        "numeric": [0, *range(len(names) + 2, len(names) + 6)],
        "rows": [[str(r["rank"] or "–"), *cell_values(r), r["condition"], seeds(r),
                  "failed" if r["first_mean"] is None else _ci(r["first_mean"], r["first_ci95"]), last(r),
                  "" if r["mean_turns"] is None else f"{r['mean_turns']:.1f}"] for r in ranked]})
    if doc["failures"]:
        page.details.append({
            "title": "Failed runs", "head": [*names, "beliefs from", "seed", "error"], "numeric": [],
            "rows": [[S.shown({**f.get("combination", {}), **f.get("set", {})}.get(n, "")) for n in names]
                     + [f["condition"], str(f["seed"]), f["error"]] for f in doc["failures"]]})
    parameters = doc.get("parameters") or {}
    if parameters:
        page.details.append({
            "title": "The game's numbers set (--set)", "head": ["name", "what", "in the game", "values"],
            "numeric": [], "rows": [[n, str(parameters[n].get("what", "")), str(parameters[n].get("declared", "")),
                                     ", ".join(map(S.shown, values[n]))] for n in names if n in parameters]})
    if isinstance(doc.get("settings"), dict):
        page.details.append(_settings_table(doc["settings"]))
    return page


def _mean_ci(x: dict, digits: int = 1, signed: bool = False) -> str:
    sign = "+" if signed else ""
    m, (lo, hi) = x["mean"], x["ci95"]
    return f"{m:{sign}.{digits}f} [{lo:{sign}.{digits}f}, {hi:{sign}.{digits}f}]"


@kind("evaluation", lambda folder: _format_of(folder / "evaluation.json") == "rdsl-evaluation",
      "rdsl evaluate (evaluation.json)")
def evaluation_page(folder: Path) -> Page:
    path = folder / "evaluation.json"
    doc = _json(path)
    if doc.get("version") != 1:
        raise ReportError(f"{path}: evaluation format version {doc.get('version')!r} is not 1")
    try:
        contenders, cells, varied = doc["contenders"], doc["cells"], [n for n, v in doc["set"].items() if len(v) > 1]
        labels = [c["label"] for c in contenders]
        page = Page("evaluation", f"Evaluation: {doc['game']}",
                    f"{len(labels)} polic{'ies' if len(labels) != 1 else 'y'} × {doc['seeds']} seeds × "
                    f"{doc['dialogues']:,} dialogues, at most {doc['max_turns']} turns; no learning, no exploration; "
                    "95% intervals over seeds, differences paired by seed")
        beliefs = {c["label"]: c["channels"] for c in contenders}
        for cell in cells:
            where = ", ".join(f"{k} = {v}" for k, v in cell["values"].items())
            rows = [[label, beliefs[label], _mean_ci(r["reward"]), _mean_ci(r["goal_rate"], 3), _mean_ci(r["turns"])]
                    for label, r in ((lab, cell["results"][lab]) for lab in labels)]
            # the order given, not the file's
            pairs = [f"{a} - {b}" for i, a in enumerate(labels) for b in labels[i + 1:]]
            rows += [[name, "paired", _mean_ci(d["reward"], 1, True), _mean_ci(d["goal_rate"], 3, True),
                      _mean_ci(d["turns"], 1, True)] for name, d in ((p, cell["differences"][p]) for p in pairs)]
            page.tables.append({"title": f"Policies{': ' + where if where else ''}", "numeric": [2, 3, 4],
                                "head": ["policy", "beliefs", "mean reward", "goal rate", "robot turns"], "rows": rows})
        if varied:
            page.tables.append({
                "title": "Mean reward by " + ", ".join(varied),
                "numeric": list(range(len(varied), len(varied) + len(labels))),
                "head": varied + labels,
                "rows": [[cell["values"][n] for n in varied]
                         + [_mean_ci(cell["results"][lab]["reward"]) for lab in labels]
                         for cell in cells]})
        page.details.append({"title": "The policies", "head": ["label", "file", "beliefs", "trained"], "numeric": [],
                             "rows": [[c["label"], c["policy"] or (f"(the game's baseline {c['baseline']})"
                                                                   if c.get("baseline") else
                                                                   "(uniformly random among the allowed acts)"),
                                       c["channels"], _trained(c.get("trained"))] for c in contenders]})
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise ReportError(f"{path}: damaged evaluation ({type(e).__name__}: {e})") from None
    plot = folder / "robustness.png"
    if varied and plot.is_file():
        page.pictures.append(Picture("Robustness", plot.read_bytes(),
                                     f"Each policy's mean reward, with its 95% interval, against {varied[0]}."))
    return page


def _trained(t: dict | None) -> str:
    if not t:
        return ""
    if "baseline" in t:
        return f"sub-games greedy from {t['sub-games']}" if t.get("sub-games") else ""
    text = f"seed {t.get('seed')}, beliefs from {t.get('channels')}, {t.get('dialogues') or 0:,} dialogues"
    return text + ("" if t.get("same_text", True) else "; on the game with other simulator numbers")


@kind("experiment", lambda folder: (folder / "results.json").is_file(), "rdsl experiment (results.json)")
def experiment_page(folder: Path) -> Page:
    res = _json(folder / "results.json")
    if not isinstance(res.get("conditions"), dict):
        raise ReportError(f"{folder / 'results.json'}: not the results of rdsl experiment (no conditions)")
    try:
        listed = [c for c in res.get("condition_list") or () if isinstance(c, str)]  # the run's order
        conditions = {c: res["conditions"][c] for c in _ordered(res["conditions"], listed)}
        w = int(res["window"])
        page = Page("experiment", f"Experiment: {res.get('game', 'a game')}",
                    f"{int(res['dialogues']):,} training dialogues × {int(res['seeds'])} seeds per condition; "
                    f"windows of {w:,}; mean [95% confidence interval of the mean over seeds]")
        unit = "session" if res.get("hierarchy") else "dialogue"
        page.tables.append({
            "title": "Average reward by condition" if res.get("hierarchy") else
                     "Average reward by where the beliefs come from",
            "head": ["condition" if res.get("hierarchy") else "beliefs from", f"first {w:,}", f"last {w:,}",
                     f"robot turns per {unit}", f"{unit}s to 90%", "states"], "numeric": [1, 2, 3, 4, 5],
            "rows": [[c, _ci(r["first_mean"], r["first_ci95"]), _ci(r["last_mean"], r["last_ci95"]),
                      f"{r['mean_turns']:.1f}", _speed(r.get("learning_speed")),
                      f"{r['states']:,}" if isinstance(r.get("states"), int) else "—"] for c, r in conditions.items()]
            + [[c, "not run", "—", "—", "—", f"{int(x['states']):,}"] for c, x in (res.get("not_run") or {}).items()],
            "note": (f"{unit.capitalize()}s to 90%: the first {unit} at which the moving mean of 100 reaches 90% of "
                     "the way from the first window's mean to the last's (per seed; mean and 95% interval). States: "
                     "the relational states of the agents that learn.")
            + "".join(f" {c}: not run, {x['why']}." for c, x in (res.get("not_run") or {}).items())})
        for table in (_agents_table(conditions), _experiment_agents_table(conditions)):
            if table is not None:
                page.tables.append(table)
        differences = _differences_table(res)
        if differences is not None:
            page.tables.append(differences)
        page.details.append({
            "title": "Per seed", "head": ["beliefs from", "seed", f"first {w:,}", f"last {w:,}"], "numeric": [1, 2, 3],
            "rows": [[c, str(s["seed"]), f"{s['first_mean']:.2f}", f"{s['last_mean']:.2f}"]
                     for c, r in conditions.items() for s in r["seeds"]]})
        if isinstance(res.get("settings"), dict):
            page.details.append(_settings_table(res["settings"]))
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
        raise ReportError(f"{folder / 'results.json'}: damaged results ({type(e).__name__}: {e})") from None
    curves = folder / "learning_curves.png"
    if curves.is_file():
        png = curves.read_bytes()
        if png[:8] != b"\x89PNG\r\n\x1a\n":
            raise ReportError(f"{curves}: not a PNG image")
        page.pictures.append(Picture("Learning curves", png,
                                     f"Average reward per window of {w:,} dialogues, mean over seeds with its 95% "
                                     "confidence interval, for each condition."))
    else:
        page.notes.append("No learning_curves.png in this folder.")
    usage = _usage(folder)
    groups: dict[str, list[int]] = {}
    if usage is not None:
        for i, r in enumerate(usage["meta"]["runs"]):
            groups.setdefault(r.get("condition") or r.get("channels") or "run", []).append(i)
        groups = {g: groups[g] for g in _ordered(groups, listed)}
    _usage_parts(page, usage, groups, "summed over the condition's seeds")
    for path in sorted(folder.glob("policy_usage.*.npz")):  # a hierarchy's sub-games, each its own agent
        sub = _usage(folder, path.name)
        assert sub is not None
        runs: dict[str, list[int]] = {}
        for i, r in enumerate(sub["meta"]["runs"]):
            runs.setdefault(r.get("condition") or "run", []).append(i)
        _usage_parts(page, sub, {g: runs[g] for g in _ordered(runs, listed)}, "summed over the condition's seeds",
                     agent=path.name[len("policy_usage."):-len(".npz")])
    return page


def _speed(x) -> str:
    """A learning speed's mean and interval (— in a results.json from before it was measured)."""
    if not isinstance(x, dict):
        return "—"
    return f"{x['mean']:,.0f} [{x['ci95'][0]:,.0f}, {x['ci95'][1]:,.0f}]"


def _agents_table(conditions: dict) -> dict | None:
    """Each condition's agents and their relational states, when some condition has several (a hierarchy)."""
    shown = {c: r["agent_states"] for c, r in conditions.items() if isinstance(r.get("agent_states"), dict)}
    if not any(len(a) > 1 for a in shown.values()):
        return None
    names = list(dict.fromkeys(n for a in shown.values() for n in a))
    return {"title": "States of the agents that learn", "head": ["condition", *names],
            "numeric": list(range(1, len(names) + 1)),
            "rows": [[c, *(f"{a[n]:,}" if n in a else "—" for n in names)] for c, a in shown.items()]}


@kind("train", lambda folder: (folder / "summary.json").is_file() and (folder / "curve.csv").is_file(),
      "rdsl train (summary.json and curve.csv)")
def train_page(folder: Path) -> Page:
    doc = _json(folder / "summary.json")
    rewards, turns = _curve(folder / "curve.csv")
    try:
        w = int(doc["window"])
        n = int(doc["dialogues"])
        page = Page("train", f"Training run: {doc.get('game', 'a game')}",
                    f"{n:,} dialogues, seed {doc['seed']}, beliefs from {doc['channels']}; windows of {w:,}")
        page.tables.append({
            "title": "Summary", "head": ["", "value"], "numeric": [1],
            "rows": [["dialogues", f"{n:,}"], ["seed", str(doc["seed"])], ["beliefs from", str(doc["channels"])],
                     ["window", f"{w:,}"], [f"mean reward, first {w:,}", f"{doc['first_mean']:.2f}"],
                     [f"mean reward, last {w:,}", f"{doc['last_mean']:.2f}"],
                     ["robot turns per dialogue", f"{doc['mean_turns']:.1f}"],
                     ["robot turns in all", f"{doc['turns']:,}"],
                     ["states with values", f"{doc['learned_states']:,}"]]})
        if isinstance(doc.get("agents"), dict):  # a hierarchy's run: its agents, the root's first
            page.tables.append(_train_agents_table(doc, n))
        if isinstance(doc.get("settings"), dict):
            page.details.append(_settings_table(doc["settings"]))
    except (KeyError, TypeError, ValueError) as e:
        raise ReportError(f"{folder / 'summary.json'}: damaged summary ({type(e).__name__}: {e})") from None
    if len(rewards):
        mw = max(1, min(w, len(rewards) // 5 or 1))
        page.pictures.append(Picture(
            "Learning curve", pictures.train_curve(rewards, turns, mw, f"{doc.get('game', '')}, seed {doc['seed']}, "
                                                                      f"beliefs from {doc['channels']}"),
            f"Reward and robot turns of each dialogue (grey) and their moving mean over {mw:,} dialogues."))
    usage = _usage(folder)
    groups = {str(doc["channels"]): [0]} if usage is not None else {}
    _usage_parts(page, usage, groups, "")
    return page


def _train_agents_table(doc: dict, sessions: int) -> dict:
    """A hierarchy's training run, per agent: its dialogues (a sub-game's: its invocations), their mean reward and
    turns, and the states it gave values."""
    rows = []
    for label, a in doc["agents"].items():
        episodes = int(a["episodes"])
        rows.append([label, f"{episodes:,}", f"{episodes / max(1, sessions):.2f}", f"{float(a['mean_reward']):.2f}",
                     f"{float(a['mean_turns']):.2f}", f"{int(a['learned_states']):,}"])
    return {"title": f"Agents ({doc.get('mode') or 'hsmq'})", "numeric": [1, 2, 3, 4, 5],
            "head": ["agent", "dialogues", "per session", "mean reward", "mean turns", "states with values"],
            "rows": rows,
            "note": "The root's dialogues are the sessions; a sub-game's are its invocations, with the reward and "
                    "turns of one of them (its own, its sub-games' included)."}


def _experiment_agents_table(conditions: dict) -> dict | None:
    """A hierarchy's experiment, per condition and agent: means over seeds of its learned states and of its turns
    and dialogues a session."""
    rows = [[c, label, f"{a['learned_states']:,.1f}", f"{a['turns_per_session']:.2f}",
             f"{a['dialogues_per_session']:.2f}",
             f"{a['reward_per_dialogue']:.2f}" if "reward_per_dialogue" in a else "—"]
            for c, r in conditions.items() for label, a in (r.get("agents") or {}).items()]
    if not rows:
        return None
    return {"title": "The agents (means over seeds)", "numeric": [2, 3, 4, 5], "rows": rows,
            "head": ["condition", "agent", "states with values", "turns a session", "dialogues a session",
                     "reward a dialogue"],
            "note": "Reward a dialogue: the mean reward of one of the agent's dialogues over the whole run (a "
                    "sub-game's dialogues are its invocations; the root's, the sessions)."}


def build(folder: Path) -> Page:
    if not folder.is_dir():
        raise ReportError(f"{folder}: no such folder")
    for k in KINDS:
        if k.detect(folder):
            return k.page(folder)
    raise ReportError(f"{folder}: no results of " + ", ".join(k.what for k in KINDS[:-1])
                      + f" or {KINDS[-1].what} in this folder")


def render(page: Page) -> str:
    from jinja2 import Environment, PackageLoader, StrictUndefined, select_autoescape

    env = Environment(loader=PackageLoader("rdsl", "templates"), undefined=StrictUndefined,
                      autoescape=select_autoescape(["html", "j2"], default=True),
                      trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True)
    return env.get_template("report.html.j2").render(page=page)


def write(folder: Path, output: Path | None = None) -> tuple[Path, Page]:
    from rdsl.compiler.game import _atomic_write

    page = build(folder)
    path = output or folder / "report.html"
    _atomic_write(path, render(page).encode("utf-8"))
    return path, page


def run(args) -> int:
    folder = Path(args.dir)
    try:
        path, page = write(folder, Path(args.output) if args.output else None)
    except ReportError as e:
        print(f"rdsl: {e}", file=sys.stderr)
        return EXIT_ERROR
    except OSError as e:
        print(f"rdsl: cannot write {args.output or folder / 'report.html'}: {e.strerror or e}", file=sys.stderr)
        return EXIT_ERROR
    if args.json:
        print(json.dumps({"report": str(path), "images": len(page.pictures)}, indent=2))
    else:
        print(f"wrote {path} ({page.kind}: {len(page.tables) + len(page.details)} tables, "
              f"{len(page.pictures)} pictures)")
    return EXIT_OK
