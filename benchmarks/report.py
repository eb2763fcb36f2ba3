"""Turn benchmark records into terminal tables, Markdown, PNG plots and comparisons.

Record schema (one dict per measured library call, see ``harness.Context.add``):
``suite, case, library, method, params, reference, note, time_s {median, q1, q3, min, max,
repeats, number}, problems_per_call, per_problem_s, accuracy {...}``.
Within a (suite, case) the record with ``reference: true`` is gavision's; every other row
gets ``speedup`` = its per-problem time / gavision's (> 1: gavision is faster).
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from pathlib import Path
from typing import Any, Iterable

__all__ = ["fmt_time", "with_speedups", "tables", "markdown", "plots", "compare", "headline",
           "speedup_matrix", "case_matrix", "matrix_text", "load"]


def fmt_time(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return "-"
    for unit, f in (("s", 1.0), ("ms", 1e-3), ("µs", 1e-6), ("ns", 1e-9)):
        if s >= f or unit == "ns":
            v = s / f
            return f"{v:.3g} {unit}" if v < 1000 else f"{v:.0f} {unit}"
    return "-"


def _key(r: dict) -> tuple[str, str]:
    return r["suite"], r["case"]


def with_speedups(records: list[dict]) -> list[dict]:
    """Copy of the records with ``speedup`` (peer time / gavision time) on every row."""
    ref: dict[tuple[str, str], float] = {}
    for r in records:
        if r.get("reference") and r.get("per_problem_s"):
            ref.setdefault(_key(r), r["per_problem_s"])
    out = []
    for r in records:
        r = dict(r)
        g = ref.get(_key(r))
        r["speedup"] = (r["per_problem_s"] / g) if (g and r.get("per_problem_s")) else None
        out.append(r)
    return out


def _acc_str(acc: dict) -> str:
    if not acc:
        return ""
    parts = []
    if "max_diff_vs_scipy" in acc:
        parts.append(f"Δ {acc['max_diff_vs_scipy']:.1e} {acc.get('unit', '')}".strip())
    if "rot_err_deg_median" in acc:
        parts.append(f"rot {acc['rot_err_deg_median']:.2e}°")
    if "trans_err_rel_median" in acc and acc.get("trans_err_median") is not None:
        parts.append(f"t {acc['trans_err_median']:.2e}")
    if "success_rate" in acc:
        parts.append(f"ok {100 * acc['success_rate']:.0f}%")
    if acc.get("false_success_rate"):
        parts.append(f"false-ok {100 * acc['false_success_rate']:.0f}%")
    return ", ".join(parts)


def _rows(records: list[dict]) -> list[list[str]]:
    rows = []
    for r in records:
        t = r.get("time_s") or {}
        spread = (f"{fmt_time(t['q1'])}–{fmt_time(t['q3'])}" if t else "-")
        sp = r.get("speedup")
        rows.append([
            r["case"],
            r["library"] + ("*" if r.get("reference") else ""),
            r["method"],
            fmt_time(t.get("median")) if t else "-",
            spread,
            fmt_time(r.get("per_problem_s")),
            "ref" if r.get("reference") else (fmt_ratio(sp) if sp else "-"),
            _acc_str(r.get("accuracy", {})),
        ])
    return rows


HEADER = ["case", "library", "method", "median/call", "IQR", "per problem",
          "gavision speed-up", "accuracy"]


def _by_suite(records: list[dict]) -> "OrderedDict[str, list[dict]]":
    out: OrderedDict[str, list[dict]] = OrderedDict()
    for r in records:
        out.setdefault(r["suite"], []).append(r)
    for suite, rs in out.items():  # group each case together, gavision first
        order = {c: i for i, c in enumerate(OrderedDict.fromkeys(r["case"] for r in rs))}
        rs.sort(key=lambda r: (order[r["case"]], not r.get("reference"),
                               r["library"] != "gavision (torch)"))
    return out


def tables(records: list[dict]) -> str:
    """Fixed-width text tables, one per suite."""
    recs = with_speedups(records)
    out = []
    for suite, rs in _by_suite(recs).items():
        rows = [HEADER] + _rows(rs)
        w = [max(len(row[i]) for row in rows) for i in range(len(HEADER))]
        out.append(f"== {suite} ==  (speed-up = peer time / gavision time; >1: gavision faster)")
        for j, row in enumerate(rows):
            out.append("  ".join(c.ljust(w[i]) for i, c in enumerate(row)).rstrip())
            if j == 0:
                out.append("  ".join("-" * x for x in w))
        out.append("")
    return "\n".join(out)


def _is_bound(r: dict) -> bool:
    return "read bound" in r["method"]


def fmt_ratio(v: float) -> str:
    return f"{v:.2g}×" if v < 0.095 else f"{v:.2f}×"


def case_matrix(records: list[dict], value, fmt: Any = fmt_ratio, *,
                include_gavision: bool = False, suites: Iterable[str] | None = None,
                case_prefix: str = "") -> "OrderedDict[str, tuple[list[str], list[list[str]]]]":
    """Per suite: (cases, rows [library method, formatted value per case...]).

    ``value(record)`` gives the number (None: no cell).  Core rows are merged over ops
    ("scipy Rotation.apply" in case "apply" becomes "scipy Rotation").
    """
    recs = with_speedups(records)
    out: OrderedDict[str, tuple[list[str], list[list[str]]]] = OrderedDict()
    for suite, rs in _by_suite(recs).items():
        if suites is not None and suite not in suites:
            continue
        rs = [r for r in rs if r["case"].startswith(case_prefix) and value(r) is not None
              and not _is_bound(r)
              and (include_gavision or not r["library"].startswith("gavision"))]

        def key(r: dict) -> str:
            return f"{r['library']} {r['method']}".replace(f".{r['case']}", "")

        cases = list(OrderedDict.fromkeys(r["case"] for r in rs))
        names = list(OrderedDict.fromkeys(key(r) for r in rs))
        if not cases:
            continue
        cell = {(key(r), r["case"]): value(r) for r in rs}
        f = fmt if callable(fmt) else fmt.format
        rows = [[n] + [f(cell[(n, c)]) if (n, c) in cell else "" for c in cases]
                for n in names]
        out[suite] = (cases, rows)
    return out


def speedup_matrix(records: list[dict]) -> "OrderedDict[str, tuple[list[str], list[list[str]]]]":
    """Per suite: gavision's speed-up (peer time / gavision time) for every peer and case."""
    return case_matrix(records, lambda r: r.get("speedup"))


def _md_matrix(title: str, first: str, cases: list[str], rows: list[list[str]]) -> list[str]:
    lines = [title, "", f"| {first} | " + " | ".join(cases) + " |",
             "|---|" + "|".join("---:" for _ in cases) + "|"]
    lines += ["| " + " | ".join(c.replace("|", "/") for c in r) + " |" for r in rows]
    return lines + [""]


def matrix_text(records: list[dict]) -> str:
    lines = []
    for suite, (cases, rows) in speedup_matrix(records).items():
        table = [["gavision speed-up vs"] + cases] + rows
        w = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
        lines.append(f"-- {suite}: peer time / gavision time (>1: gavision faster) --")
        lines += ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)).rstrip() for r in table]
        lines.append("")
    return "\n".join(lines)


def headline(records: list[dict]) -> list[str]:
    """One line per (suite, peer method): the geometric mean of gavision's speed-ups."""
    recs = with_speedups(records)
    acc: OrderedDict[tuple[str, str, str], list[float]] = OrderedDict()
    for r in recs:
        if r.get("speedup") and not r["library"].startswith("gavision") and not _is_bound(r):
            acc.setdefault((r["suite"], r["library"], r["method"]), []).append(r["speedup"])
    lines = []
    for (suite, lib, method), xs in acc.items():
        g = math.exp(sum(math.log(x) for x in xs) / len(xs))
        lines.append(f"{suite}: gavision vs {lib} {method}: {g:.2f}× (geo-mean over "
                     f"{len(xs)} case{'s' if len(xs) > 1 else ''}; range {min(xs):.2f}–"
                     f"{max(xs):.2f}×)")
    return lines


def markdown(result: dict) -> str:
    recs = with_speedups(result["records"])
    m = result["machine"]
    lines = [
        "# gavision benchmark report",
        "",
        f"Mode `{result['config']['mode']}`, seed {result['config']['seed']}, "
        f"{result['threads']['requested']} thread(s) per library, "
        f"created {result['created']}, {result['elapsed_s']:.0f} s.",
        "",
        f"Machine: {m['cpu_model']}, {m['logical_cores']} logical cores, {m['platform']}, "
        f"Python {m['python']}.",
        "",
        f"Command: `{result.get('command', '?')}`. Threads: BLAS "
        f"{result['threads'].get('blas', {}).get('method', '?')} "
        f"{result['threads'].get('blas', {}).get('pools', [])}, torch "
        f"{result['threads'].get('torch')}, OpenCV {result['threads'].get('cv2')}, env "
        f"OMP/OPENBLAS/MKL = {result['threads'].get('requested')}.",
        "",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in result["versions"].items()
                                   if v is not None) + ".",
        "",
        "Times are medians of repeated calls (IQR in the next column); inputs are prepared "
        "and outputs converted outside the timed call. *speed-up* = the peer's time per "
        "problem / gavision's (> 1 means gavision is faster). `*` marks gavision's "
        "reference row of each case.",
        "",
        "## Speed-ups, success rates and accuracy by case",
        "",
    ]
    for suite, (cases, rows) in speedup_matrix(result["records"]).items():
        lines += _md_matrix(f"### {suite}: gavision speed-up (peer time / gavision time)",
                            "vs", cases, rows)
    acc = lambda k: (lambda r: r.get("accuracy", {}).get(k))  # noqa: E731
    for suite, (cases, rows) in case_matrix(result["records"], acc("success_rate"),
                                            "{:.0%}", include_gavision=True,
                                            suites=["ransac"]).items():
        lines += _md_matrix("### RANSAC success rate (rotation < 1°, translation < 5 %)",
                            "library", cases, rows)
    for suite, (cases, rows) in case_matrix(result["records"], acc("false_success_rate"),
                                            "{:.0%}", include_gavision=True,
                                            suites=["ransac"]).items():
        lines += _md_matrix("### RANSAC false successes (reported success, pose wrong)",
                            "library", cases, rows)
    for suite, (cases, rows) in case_matrix(result["records"], acc("rot_err_deg_median"),
                                            "{:.3g}°", include_gavision=True, suites=["pnp"],
                                            case_prefix="noise").items():
        lines += _md_matrix("### PnP median rotation error vs pixel noise (N = 100)",
                            "library", cases, rows)
    bounds = [r for r in recs if _is_bound(r) and r.get("speedup")]
    for r in bounds:
        lines.append(f"- {r['suite']} {r['case']}: gavision takes {1 / r['speedup']:.1f}× the "
                     f"memory-read bound ({fmt_time(r['per_problem_s'])} for one pass).")
    if bounds:
        lines.append("")
    for suite, rs in _by_suite(recs).items():
        lines += [f"## {suite}", "", "| " + " | ".join(HEADER) + " |",
                  "|" + "|".join("---" for _ in HEADER) + "|"]
        lines += ["| " + " | ".join(c.replace("|", "/") for c in row) + " |"
                  for row in _rows(rs)]
        notes = sorted({r["note"] for r in rs if r.get("note")})
        if notes:
            lines += [""] + [f"- {n}" for n in notes]
        lines.append("")
    if result.get("skipped"):
        lines += ["## Skipped", ""] + [f"- {s}" for s in result["skipped"]] + [""]
    for p in result.get("plots", []):
        lines += [f"![{p}]({p})", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------- plots
def _series(records: Iterable[dict], suite: str, prefix: str, xparam: str, yfun) -> dict:
    out: OrderedDict[str, list[tuple[float, float]]] = OrderedDict()
    for r in records:
        if r["suite"] != suite or not r["case"].startswith(prefix):
            continue
        x = r["params"].get(xparam)
        y = yfun(r)
        if x is None or y is None:
            continue
        out.setdefault(f"{r['library']} {r['method']}", []).append((float(x), float(y)))
    return {k: sorted(v) for k, v in out.items()}


_LIB_COLORS = {"gavision": "tab:red", "gavision (torch)": "tab:red", "scipy": "tab:blue",
               "numpy": "tab:gray", "roma": "tab:green", "pycolmap": "tab:purple",
               "opencv": "tab:orange", "poselib": "tab:brown", "kornia": "tab:pink"}
_MARKERS = ["o", "s", "^", "D", "v", "P"]
_LINES = ["-", "-.", ":", "--"]


def _styles(labels: list[str]) -> dict[str, dict]:
    """One colour per library (the same in every plot); methods of a library differ in marker
    and line style; gavision drawn thick and underneath (coinciding peers stay visible), its
    torch backend dashed."""
    out: dict[str, dict] = {}
    count: dict[str, int] = {}
    for lab in labels:
        lib = "gavision (torch)" if lab.startswith("gavision (torch)") else lab.split(" ")[0]
        i = count.get(lib, 0)
        count[lib] = i + 1
        st = {"color": _LIB_COLORS.get(lib, "black"), "marker": _MARKERS[i % len(_MARKERS)],
              "linestyle": _LINES[i % len(_LINES)], "linewidth": 1.4, "markersize": 5,
              "zorder": 3}
        if lib.startswith("gavision"):  # thick, underneath: peers that coincide stay visible
            st.update(linewidth=3.2, markersize=8, zorder=2, alpha=0.85)
            if lib == "gavision (torch)":
                st.update(linestyle="--", linewidth=1.8, marker="s")
        if "read bound" in lab:
            st.update(color="black", marker="x", markersize=9, linestyle="none")
        out[lab] = st
    return out


def _panel(ax, series: dict, title: str, xlabel: str, ylabel: str, logx=True, logy=True,
           styles: dict | None = None, jitter: float = 0.0):
    """One axis; ``jitter`` shifts series sideways (linear x) so equal curves stay visible."""
    styles = styles or _styles(list(series))
    n = len(series)
    for i, (label, pts) in enumerate(series.items()):
        xs, ys = zip(*pts)
        if jitter:
            xs = tuple(x + jitter * (i - (n - 1) / 2) for x in xs)
        ax.plot(xs, ys, label=label, **styles.get(label, {}))
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    if series:
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=1,
                  frameon=False)


def _legend(fig, axs, ncol: int = 3) -> None:
    """One legend for the figure, below the panels (no curve hidden under it)."""
    seen: dict[str, Any] = {}
    for ax in axs:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lab, h)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="lower center", ncol=ncol,
                   fontsize=7.5, frameon=False)


def _figure(plt, npanels: int, nlabels: int, width: float = 5.6, height: float = 3.9):
    fig, axs = plt.subplots(1, npanels, figsize=(width * max(npanels, 1),
                                                  height + 0.16 * nlabels + 0.4), squeeze=False)
    return fig, list(axs[0]), 0.0


def plots(records: list[dict], out_dir: Path) -> list[str]:
    """Write the PNG plots that have data; return their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[str] = []
    per_problem = lambda r: r.get("per_problem_s")  # noqa: E731

    def save(fig, name, bottom_in):
        fig.tight_layout(rect=(0, bottom_in / fig.get_figheight(), 1, 1))
        fig.savefig(out_dir / name, dpi=80)
        plt.close(fig)
        written.append(name)

    def multi(name, panels, ncol=3, **kw):
        """panels: [(series, title, xlabel, ylabel, panel kwargs)]; one shared legend."""
        most = max(len(p[0]) for p in panels)
        fig, axs, bottom = _figure(plt, len(panels), most, **kw)
        for ax, (series, title, xl, yl, pkw) in zip(axs, panels):
            pkw = dict(pkw)
            ylim = pkw.pop("ylim", None)
            _panel(ax, series, title, xl, yl, **pkw)
            if ylim:
                ax.set_ylim(*ylim)
        save(fig, name, 0.0)

    def acc(key):
        return lambda r: r.get("accuracy", {}).get(key)

    # accuracy vs pixel noise (PnP); sigma = 0 (errors ~1e-14) is in the tables, not here
    def positive(series: dict) -> dict:
        return {k: [p for p in v if p[0] > 0] for k, v in series.items()
                if any(p[0] > 0 for p in v)}

    rot = positive(_series(records, "pnp", "noise", "pixel_noise", acc("rot_err_deg_median")))
    if rot:
        tr = positive(_series(records, "pnp", "noise", "pixel_noise", acc("trans_err_rel_median")))
        lin = {"logx": False, "logy": False}
        multi("accuracy_vs_noise.png", [
            (rot, "PnP N = 100: median rotation error", "pixel noise σ (px)",
             "rotation error (deg)", lin),
            (tr, "PnP N = 100: median translation error", "pixel noise σ (px)",
             "|t − t_gt| / |t_gt|", lin)])

    # success and time vs outlier ratio (RANSAC)
    rg = _series(records, "ransac", "rigid", "outlier_ratio", acc("success_rate"))
    pn = _series(records, "ransac", "pnp", "outlier_ratio", acc("success_rate"))
    if rg or pn:
        lin = {"logx": False, "logy": False, "ylim": (-0.05, 1.05), "jitter": 0.008}
        multi("success_vs_outliers.png", [
            (rg, "rigid RANSAC: success rate (rot < 1°, t < 5%)", "outlier ratio",
             "success rate", lin),
            (pn, "PnP RANSAC: success rate (rot < 1°, t < 5%)", "outlier ratio",
             "success rate", lin)])
        tg = _series(records, "ransac", "rigid", "outlier_ratio", per_problem)
        tp = _series(records, "ransac", "pnp", "outlier_ratio", per_problem)
        multi("ransac_time_vs_outliers.png", [
            (tg, "rigid RANSAC: time per problem", "outlier ratio", "seconds",
             {"logx": False}),
            (tp, "PnP RANSAC: time per problem", "outlier ratio", "seconds",
             {"logx": False})])

    # time vs N (single problem)
    panels = []
    for s_ in ("rotation", "rigid", "pnp"):
        d = _series(records, s_, "single", "N", per_problem)
        if d:
            panels.append((d, f"{s_}: one problem, time vs N", "N (correspondences)",
                           "seconds per problem", {}))
    if panels:
        multi("time_vs_n.png", panels)

    # time vs batch size
    panels = []
    for s_ in ("rigid", "pnp"):
        d = _series(records, "batch", s_, "B", per_problem)
        if d:
            n = next((r["params"].get("N") for r in records
                      if r["suite"] == "batch" and r["case"].startswith(s_)), "?")
            panels.append((d, f"{s_} (N = {n}): time per problem vs batch size",
                           "batch size B", "seconds per problem", {}))
    if panels:
        multi("time_vs_batch.png", panels)

    # core: speed-up over scipy per op
    core = [r for r in with_speedups(records) if r["suite"] == "core" and r.get("speedup")
            and r["library"] in ("scipy", "roma")]
    if core:
        fig, ax = plt.subplots(figsize=(9, 4))
        labels = [f"{r['case']}\nvs {r['library']}" for r in core]
        vals = [r["speedup"] for r in core]
        bars = ax.bar(range(len(vals)), vals,
                      color=["tab:green" if v >= 1 else "tab:gray" for v in vals])
        ax.axhline(1.0, color="k", linewidth=0.8)
        ax.axhline(2.0, color="tab:green", linewidth=0.8, linestyle=":")
        ax.set_xticks(range(len(vals)), labels, fontsize=7)
        ax.set_yscale("log")
        ax.set_ylabel("gavision speed-up (×)")
        B = core[0]["params"].get("B")
        ax.set_title(f"core rotor ops on B = {B}: scipy (or roma) time / gavision time",
                     fontsize=10)
        for b, v in zip(bars, vals):
            ax.text(b.get_x() + b.get_width() / 2, v, f"{v:.1f}×", ha="center",
                    va="bottom", fontsize=7)
        save(fig, "core_speedup.png", 0.0)
    return written


# ---------------------------------------------------------------------------------- compare
def compare(old: dict, new: dict) -> str:
    """Per matching (suite, case, library, method): new/old time and accuracy changes."""
    def index(res: dict) -> dict:
        return {(r["suite"], r["case"], r["library"], r["method"]): r for r in res["records"]}

    a, b = index(old), index(new)
    rows = [["suite", "case", "library", "method", "old", "new", "new/old", "accuracy change"]]
    for k, rn in b.items():
        ro = a.get(k)
        if ro is None:
            continue
        to, tn = ro.get("per_problem_s"), rn.get("per_problem_s")
        ratio = f"{tn / to:.2f}×" if (to and tn) else "-"
        accs = []
        for key in ("rot_err_deg_median", "success_rate", "max_diff_vs_scipy"):
            x, y = ro.get("accuracy", {}).get(key), rn.get("accuracy", {}).get(key)
            if x is not None and y is not None and x != y:
                accs.append(f"{key} {x:.3g}→{y:.3g}")
        rows.append([*k, fmt_time(to), fmt_time(tn), ratio, "; ".join(accs)])
    gone = sorted(set(a) - set(b))
    added = sorted(set(b) - set(a))
    gv = [b[k]["per_problem_s"] / a[k]["per_problem_s"] for k in b
          if k in a and k[2] == "gavision" and a[k].get("per_problem_s")
          and b[k].get("per_problem_s")]
    w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [f"comparison against {old.get('created', '?')} ({old['config']['mode']}) "
             f"— new/old < 1: faster now"]
    lines += ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)).rstrip() for r in rows]
    if gv:
        g = math.exp(sum(math.log(x) for x in gv) / len(gv))
        lines.append(f"gavision (numpy) rows: geometric mean new/old = {g:.2f}× over "
                     f"{len(gv)} rows (timing noise between runs is up to ~2×)")
    if added:
        lines.append(f"{len(added)} new rows not in the old file")
    if gone:
        lines.append(f"{len(gone)} old rows not measured now")
    return "\n".join(lines)


def load(path: str | Path) -> dict:
    with open(path) as f:
        return json.load(f)
