"""Leaderboard tables and plots from result CSVs.

* one table per suite with a layout (``Suite.layout``): a row per method, a column per task
  group with the suite's headline metric (mean cumulative reward, or success rate with an
  optional average and parameter count, as the ReactVLA paper's Tables I and II), and the
  inference latency;
* ``runs``: every (env, method) aggregate with episodes, reward, success and latency;
  ``auto`` adds it for the envs that no suite's layout covers (gymnasium-robotics, a
  user's own).

The best value of each column is bold, with the direction right (reward and success:
higher is better; latency and parameters: lower is better), unless the column has a single
value or every value ties. Missing cells print "--".
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from .registry import layouts
from .results import latest_rows, read_rows
from .suites import Layout
from .summary import Aggregate, aggregate

FORMATS = ("md", "latex", "html", "csv")
GENERIC_TABLES = ("auto", "runs")

HIGHER, LOWER = "higher", "lower"


def table_names() -> list[str]:
    """What ``--table`` takes: auto, runs and every suite layout's name."""
    return [*GENERIC_TABLES, *layouts()]


@dataclass
class Column:
    title: str
    better: str | None  # HIGHER, LOWER or None (not compared)
    digits: int = 2


@dataclass
class Table:
    caption: str
    columns: list[Column]
    rows: list[list[str | float | None]]  # first cell: the method's name

    def best(self, index: int) -> float | None:
        column = self.columns[index]
        values = [row[index] for row in self.rows if isinstance(row[index], int | float)
                  and not math.isnan(row[index])]
        # nothing to win where a column has one value, or where every value ties
        if column.better is None or len(set(values)) < 2:
            return None
        return max(values) if column.better == HIGHER else min(values)


def _pooled_latency(aggs: Sequence[Aggregate]) -> float | None:
    values = [a.latency_ms_mean for a in aggs if a.latency_ms_mean is not None]
    return sum(values) / len(values) if values else None


def _by_method(aggs: Sequence[Aggregate]) -> dict[str, list[Aggregate]]:
    methods: dict[str, list[Aggregate]] = {}
    for agg in aggs:
        methods.setdefault(agg.method, []).append(agg)
    return methods


def _metric(layout: Layout, group: Sequence[Aggregate]) -> float | None:
    """The layout's headline metric over the aggregates of one cell, episode-weighted."""
    episodes = sum(a.episodes for a in group)
    if not episodes:
        return None
    if layout.metric == "success":
        return 100.0 * sum(a.successes for a in group) / episodes
    return sum(a.reward_mean * a.episodes for a in group) / episodes


def layout_table(layout: Layout, aggs: Sequence[Aggregate]) -> Table:
    """The table of a suite's ``layout``, of the aggregates whose env it covers."""
    columns = [Column("Method", None)]
    columns += [Column(title, HIGHER, layout.digits) for title, _ in layout.columns]
    if layout.average:
        columns.append(Column("Average", HIGHER, layout.digits))
    if layout.params:
        columns.append(Column("Params", LOWER, 0))
    columns.append(Column("Latency (ms)", LOWER, 1))
    covered = layout.env_ids()
    rows = []
    for method, members in _by_method([a for a in aggs if a.env_id in covered]).items():
        cells = [_metric(layout, [a for a in members if a.env_id in ids]) if any(
            a.env_id in ids for a in members) else None for _, ids in layout.columns]
        row: list = [method, *cells]
        if layout.average:
            row.append(sum(cells) / len(cells) if all(c is not None for c in cells)
                       else None)
        if layout.params:
            row.append(next((a.policy_params for a in members if a.policy_params), None))
        row.append(_pooled_latency(members))
        rows.append(row)
    return Table(layout.caption, columns, rows)


def runs_table(aggs: Sequence[Aggregate]) -> Table:
    columns = [Column("Method", None), Column("Env", None), Column("Episodes", None, 0),
               Column("Reward", HIGHER), Column("Success (%)", HIGHER, 1),
               Column("At end (%)", HIGHER, 1), Column("Latency (ms)", LOWER, 1)]
    rows = [[a.method, a.env_id, a.episodes, a.reward_mean, 100.0 * a.success_rate,
             None if a.success_at_end_rate is None else 100.0 * a.success_at_end_rate,
             a.latency_ms_mean] for a in aggs]
    return Table("Every evaluated (method, environment) pair. Success: reached at some "
                 "step; at end: holding at the last step.", columns, rows)


def tables_for(aggs: Sequence[Aggregate], kind: str) -> list[Table]:
    """The tables of ``kind``: a layout's name, ``runs``, or ``auto`` (a table per suite
    layout that covers some results, then the runs table of the results none covers)."""
    known = layouts()
    if kind == "runs":
        return [runs_table(aggs)]
    if kind in known:
        return [layout_table(known[kind], aggs)]
    if kind != "auto":
        raise ValueError(f"unknown table {kind!r}; choose one of {', '.join(table_names())}")
    chosen, covered = [], set()
    for layout in known.values():
        ids = layout.env_ids()
        if any(a.env_id in ids for a in aggs):
            chosen.append(layout_table(layout, aggs))
            covered |= ids
    others = [a for a in aggs if a.env_id not in covered]
    if others:
        chosen.append(runs_table(others))
    return chosen


# ------------------------------------------------------------------------------ rendering

def _text(value: str | float | None, column: Column) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "--"
    if isinstance(value, str):
        return value
    if column.digits == 0:
        return f"{value:,.0f}" if column.title == "Params" else f"{value:.0f}"
    return f"{value:.{column.digits}f}"


def _cells(table: Table, bold: Callable[[str], str], escape: Callable[[str], str]):
    bests = [table.best(index) for index in range(len(table.columns))]  # once per column
    for row in table.rows:
        cells = []
        for value, column, best in zip(row, table.columns, bests, strict=True):
            text = escape(_text(value, column))
            if best is not None and isinstance(value, int | float) and value == best:
                text = bold(text)
            cells.append(text)
        yield cells


def to_markdown(table: Table) -> str:
    lines = [f"<!-- {table.caption} -->",
             "| " + " | ".join(c.title for c in table.columns) + " |",
             "|" + "|".join("---" if i == 0 else "---:" for i in range(len(table.columns))) + "|"]
    for cells in _cells(table, lambda t: f"**{t}**", lambda t: t.replace("|", "\\|")):
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                  "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                  "^": r"\textasciicircum{}"}


def latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(char, char) for char in text)


def to_latex(table: Table) -> str:
    """A booktabs ``table`` environment (needs ``\\usepackage{booktabs}``)."""
    spec = "l" + "c" * (len(table.columns) - 1)
    lines = [r"\begin{table}[t]", r"\centering", r"\small",
             rf"\caption{{{latex_escape(table.caption)}}}", rf"\begin{{tabular}}{{{spec}}}",
             r"\toprule",
             " & ".join(latex_escape(c.title) for c in table.columns) + r" \\", r"\midrule"]
    for cells in _cells(table, lambda t: rf"\textbf{{{t}}}", latex_escape):
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def to_html(table: Table) -> str:
    head = "".join(f"<th>{html.escape(c.title)}</th>" for c in table.columns)
    body = "\n".join(
        "    <tr>" + "".join(f"<td>{cell}</td>" for cell in cells) + "</tr>"
        for cells in _cells(table, lambda t: f"<strong>{t}</strong>", html.escape))
    return (f"<table>\n  <caption>{html.escape(table.caption)}</caption>\n"
            f"  <thead><tr>{head}</tr></thead>\n  <tbody>\n{body}\n  </tbody>\n</table>\n")


def to_csv(table: Table) -> str:
    import csv
    import io

    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow([c.title for c in table.columns])
    for row in table.rows:
        writer.writerow(["" if value is None else value if isinstance(value, str)
                         else f"{value:.{column.digits}f}" for value, column in zip(
                             row, table.columns, strict=True)])
    return buffer.getvalue()


RENDERERS = {"md": to_markdown, "latex": to_latex, "html": to_html, "csv": to_csv}


def render(tables: Sequence[Table], fmt: str) -> str:
    return "\n".join(RENDERERS[fmt](table) for table in tables)


def load(paths: Sequence[str | Path]) -> list[Aggregate]:
    """The aggregates of the result files' rows, the newest row of each episode."""
    rows = []
    for path in paths:
        rows.extend(read_rows(path))
    return aggregate(latest_rows(rows))


# ---------------------------------------------------------------------------------- plot

def plot(aggs: Sequence[Aggregate], path: str | Path) -> None:
    """Success (a panel per suite whose metric is success, on a 0 to 100 % axis) or reward
    (a panel per env) against latency per method, on a log latency axis: the paper's
    Fig. 1. Panels fill a grid of up to three columns; each method has its own colour and
    marker."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import LogLocator, NullFormatter

    success_panels = {env_id: f"{layout.title or layout.name} success (%)"
                      for layout in layouts().values() if layout.metric == "success"
                      for env_id in layout.env_ids()}
    panels: dict[str, list[tuple[str, float, float]]] = {}
    for agg in aggs:
        if agg.latency_ms_mean is None:
            continue
        if agg.env_id in success_panels:
            panels.setdefault(success_panels[agg.env_id], []).append(
                (agg.method, agg.latency_ms_mean, 100.0 * agg.success_rate))
        else:
            panels.setdefault(f"{agg.env_id} reward", []).append(
                (agg.method, agg.latency_ms_mean, agg.reward_mean))
    if not panels:
        raise ValueError("no rows with latency to plot")
    methods = list(dict.fromkeys(method for points in panels.values() for method, *_ in points))
    # a colour and a marker of its own for each method (20 colours, then the markers vary)
    palette = [f"C{i}" for i in range(10)] + [plt.cm.tab20(i) for i in range(1, 20, 2)]
    markers = "osD^vP*Xph<>"
    style = {method: (palette[i % len(palette)], markers[(i // 10 + i) % len(markers)])
             for i, method in enumerate(methods)}
    columns = min(3, len(panels))
    rows = math.ceil(len(panels) / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(5 * columns, 4 * rows), squeeze=False)
    flat = list(axes.ravel())
    for axis, (title, points) in zip(flat, sorted(panels.items()), strict=False):
        for method, latency, value in points:
            colour, marker = style[method]
            axis.scatter(latency, value, s=60, color=colour, marker=marker, label=method)
        axis.set_xscale("log")
        latencies = [latency for _, latency, _ in points if latency > 0]
        if latencies:  # whole decades at both ends: labelled ticks on every panel
            axis.set_xlim(10 ** math.floor(math.log10(min(latencies)) - 0.05),
                          10 ** math.ceil(math.log10(max(latencies)) + 0.05))
        axis.xaxis.set_major_locator(LogLocator(numticks=6))  # readable, never crowded
        axis.xaxis.set_minor_formatter(NullFormatter())
        axis.set_xlabel("inference latency (ms, log scale)")
        axis.set_ylabel(title)
        if title.endswith("success (%)"):
            axis.set_ylim(-3, 103)  # a rate: the whole 0 to 100 % axis
        axis.grid(True, alpha=0.3)
    for axis in flat[len(panels):]:
        axis.set_visible(False)
    # one legend for all panels, below them: long method names never squeeze the axes
    handles = {label: handle for axis in flat
               for handle, label in zip(*axis.get_legend_handles_labels(), strict=True)}
    figure.legend(handles.values(), handles.keys(), loc="lower center", fontsize=8,
                  ncol=min(2, len(handles)), frameon=False)
    legend_rows = math.ceil(len(handles) / 2)
    figure.tight_layout(rect=(0, min(0.5, 0.06 * legend_rows / rows), 1, 1))
    figure.savefig(path, dpi=120)
    plt.close(figure)
