"""The pictures of a run, as PNG bytes: a training curve, the learned policy's heatmap, the visited states.

Every function returns the bytes of one PNG. matplotlib writes no date or version into them
(`metadata={"Software": None}`), so the same inputs give the same bytes.
"""

from __future__ import annotations

import io

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    _plt().close(fig)
    return buf.getvalue()


def moving_mean(values: np.ndarray, window: int) -> np.ndarray:
    """The mean of each run of `window` consecutive values (len(values) - window + 1 of them)."""
    values = np.asarray(values, dtype=float)
    w = max(1, min(window, len(values)))
    c = np.concatenate([[0.0], np.cumsum(values)])
    return (c[w:] - c[:-w]) / w


def train_curve(rewards: np.ndarray, turns: np.ndarray, window: int, title: str) -> bytes:
    """Reward and robot turns per dialogue of one training run, with their moving means over `window`."""
    plt = _plt()
    n = len(rewards)
    w = max(1, min(window, n))
    x = np.arange(1, n + 1)
    xm = np.arange(w, n + 1)
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 5.6), dpi=120, sharex=True, height_ratios=(2, 1))
    a.plot(x, rewards, lw=0.5, color="0.75", label="each dialogue")
    a.plot(xm, moving_mean(rewards, w), color="C0", lw=1.6, label=f"moving mean of {w:,}")
    a.set_ylabel("reward")
    a.set_title(title)
    a.grid(alpha=0.3)
    a.legend(loc="lower right")
    b.plot(x, turns, lw=0.5, color="0.75")
    b.plot(xm, moving_mean(turns, w), color="C1", lw=1.6)
    b.set_ylabel("robot turns")
    b.set_xlabel("training dialogues")
    b.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def shares(acts: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The share of each act in each form ([forms × acts]); NaN where the form does not allow the act,
    and on the whole row of a form the window never visited."""
    acts = np.asarray(acts, dtype=float)
    total = acts.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(total > 0, acts / np.where(total > 0, total, 1), np.nan)
    out[~np.asarray(mask, dtype=bool)] = np.nan
    return out


def policy_heatmap(acts: np.ndarray, mask: np.ndarray, forms: list[str], system_acts: list[str], title: str) -> bytes:
    """The share of each act in each form over the last window; grey where masked or unvisited."""
    plt = _plt()
    import matplotlib.colors as mcolors

    share = shares(acts, mask)
    rows = np.asarray(acts).sum(axis=1)
    n_forms, n_acts = share.shape
    fig, ax = plt.subplots(figsize=(2.6 + 0.36 * n_acts, 1.8 + 0.3 * n_forms), dpi=110)
    cmap = plt.get_cmap("Blues").with_extremes(bad="#e6e6e6")
    im = ax.imshow(np.ma.masked_invalid(share), cmap=cmap, norm=mcolors.Normalize(0, 1), aspect="auto",
                   interpolation="nearest")
    for i in range(n_forms):
        for j in range(n_acts):
            v = share[i, j]
            if not np.isnan(v) and v > 0:
                ax.text(j, i, f"{100 * v:.0f}", ha="center", va="center", fontsize=6.5,
                        color="white" if v > 0.6 else "black")
    ax.set_xticks(range(n_acts), system_acts, rotation=90, fontsize=7)
    labels = [f"{f}  ({int(r):,})" if r else f"{f}  (not visited)" for f, r in zip(forms, rows)]
    ax.set_yticks(range(n_forms), labels, fontsize=7)
    ax.set_xlabel("system act")
    ax.set_ylabel("form  (robot turns in the window)")
    ax.set_title(title, fontsize=10)
    cb = fig.colorbar(im, ax=ax, fraction=0.03, pad=0.02)
    cb.set_label("share of the form's turns (%, in the cells)", fontsize=8)
    fig.tight_layout()
    return _png(fig)


def visits(form_visits: dict[str, np.ndarray], hists: dict[str, np.ndarray], forms: list[str], title: str) -> bytes:
    """Robot turns per form (left) and how many states were visited how often (right), one series per label
    (a condition, or one run); the values are means over the label's runs."""
    plt = _plt()
    labels = list(form_visits)
    n_forms = len(forms)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 1.6 + 0.26 * n_forms), dpi=110, width_ratios=(1.1, 1))
    h = 0.8 / max(1, len(labels))
    y = np.arange(n_forms)
    for k, name in enumerate(labels):
        v = np.asarray(form_visits[name], dtype=float)
        a.barh(y - 0.4 + h * (k + 0.5), np.where(v > 0, v, np.nan), height=h, label=name, color=f"C{k}")
    a.set_yticks(y, forms, fontsize=7)
    a.invert_yaxis()
    a.set_xscale("log")
    a.set_xlabel("robot turns in the form (whole run, log scale)")
    a.set_title("visits per form", fontsize=10)
    a.grid(alpha=0.3, axis="x")
    if len(labels) > 1:
        a.legend(fontsize=8)
    last = max((int(np.flatnonzero(np.asarray(hh) > 0).max()) for hh in hists.values() if np.any(np.asarray(hh) > 0)),
               default=0)
    bins = np.arange(last + 1)
    for k, name in enumerate(labels):
        hh = np.asarray(hists[name], dtype=float)[: last + 1]
        b.step(bins, np.where(hh > 0, hh, np.nan), where="mid", color=f"C{k}", label=name, lw=1.5)
        b.plot(bins, np.where(hh > 0, hh, np.nan), "o", ms=3, color=f"C{k}")
    b.set_xticks(bins, [f"{2**i:,}" for i in bins], rotation=90, fontsize=7)
    b.set_yscale("log")
    b.set_xlabel("visits to a state (bin from 2^k to 2^(k+1) − 1)")
    b.set_ylabel("states")
    b.set_title("visits per state", fontsize=10)
    b.grid(alpha=0.3)
    if len(labels) > 1:
        b.legend(fontsize=8)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return _png(fig)
