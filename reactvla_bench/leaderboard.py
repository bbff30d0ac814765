"""Leaderboard tables, pages and plots from result CSVs.

* one table per suite with a layout (``Suite.layout``): a row per method, a column per task
  group with the suite's headline metric (mean cumulative reward, or success rate with an
  optional average and parameter count, as the ReactVLA paper's Tables I and II), and the
  inference latency;
* ``runs``: every (env, method) aggregate with episodes, reward, success and latency;
  ``auto`` adds it for the envs that no suite's layout covers (gymnasium-robotics, a
  user's own).

Every measured cell is an ``Estimate``: its value, the episodes behind it and a 95 %
interval (Student t for means, Wilson for success rates). Rows are sorted by the headline
metric. Reference points (``hold``, ``random``, ``scripted``, ``replay``: the ``reference``
trait) are listed after the methods and marked; the best method of each column is bold,
with the direction right (reward and success: higher is better; latency and parameters:
lower), unless the column has a single value or every value ties. Missing cells print "--".

A method's full label (policy, checkpoint, overrides, timing, step limit, env arguments)
can be long: the tables show a short name and a legend maps it to the full settings, so
a LaTeX table fits an article column. ``html_page`` is a self-contained page (inline CSS
and JS, no network) with sortable columns, the intervals, the plot and the provenance.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import io
import math
import platform
import re
import string
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from .registry import layouts, suite_for
from .results import FILLED, csv_line, latest_rows, provenance, read_rows
from .stats import Z975, mean_interval, wilson_interval
from .suites import Layout, PlanSettings
from .summary import Aggregate, aggregate, printable

FORMATS = ("md", "latex", "html", "csv")
GENERIC_TABLES = ("auto", "runs", "terms", "reactivity", "reactivity-cells")

HIGHER, LOWER = "higher", "lower"
REFERENCE_MARK = "\u2020"  # a dagger after the name
REFERENCE_NOTE = "a reference point (a trivial or scripted policy), not compared"


def table_names() -> list[str]:
    """What ``--table`` takes: auto, runs and every suite layout's name."""
    return [*GENERIC_TABLES, *layouts()]


@dataclass(frozen=True)
class Estimate:
    """A measured cell: the value, the episodes behind it, and its 95% interval."""

    value: float
    n: int
    low: float | None = None
    high: float | None = None


Cell = Estimate | float | int | str | None


def _number(cell: Cell) -> float | None:
    value = cell.value if isinstance(cell, Estimate) else cell
    if isinstance(value, int | float) and not math.isnan(value):
        return float(value)
    return None


@dataclass
class Column:
    title: str
    better: str | None  # HIGHER, LOWER or None (not compared)
    digits: int = 2
    count: bool = False  # a count shown compactly (14.6M), as the Params column
    group: bool = False  # LaTeX: a row of its own above each run of equal values (Env)


@dataclass
class Row:
    name: str  # the short name the table shows, unique within the table
    method: str  # the full label: every setting that tells this entry apart
    reference: bool  # a reference point: marked, listed last, never bold
    cells: list[Cell]  # one per column after "Method"


@dataclass
class Table:
    caption: str
    columns: list[Column]  # the first is "Method"
    rows: list[Row]
    notes: list[str] = field(default_factory=list)  # below the legend, e.g. what a CI is

    def group_of(self, row: Row) -> tuple:
        """The row's values of the group columns (Env): rows compete within a group."""
        return tuple(row.cells[i - 1] for i, column in enumerate(self.columns)
                     if column.group)

    def best(self, index: int, group: tuple = ()) -> float | None:
        """The best methods' value of column ``index`` (>= 1) among the rows of ``group``,
        or None where there is nothing to win: a column of one value, or where every value
        ties. Reference points do not compete."""
        column = self.columns[index]
        values = [v for row in self.rows if not row.reference and self.group_of(row) == group
                  for v in [_number(row.cells[index - 1])] if v is not None]
        if column.better is None or len(set(values)) < 2:
            return None
        return max(values) if column.better == HIGHER else min(values)

    def bests(self, row: Row) -> list[float | None]:
        """The best value of each column after "Method" in ``row``'s group."""
        group = self.group_of(row)
        return [self.best(index, group) for index in range(1, len(self.columns))]

    def legend(self) -> list[tuple[str, str]]:
        """(short name, full settings) for every row whose name abbreviates its label."""
        pairs = {row.name: row.method for row in self.rows if row.name != row.method}
        return list(pairs.items())


# ------------------------------------------------------------------------------ the cells

def _success(group: Sequence[Aggregate]) -> Estimate | None:
    episodes = sum(a.episodes for a in group)
    if not episodes:
        return None
    successes = sum(a.successes for a in group)
    low, high = wilson_interval(successes, episodes)
    return Estimate(100.0 * successes / episodes, episodes, 100.0 * low, 100.0 * high)


def _mean(values: Sequence[float]) -> Estimate | None:
    interval = mean_interval(values)
    if interval is None:
        return None
    mean, low, high = interval
    return Estimate(mean, len(values), low, high)


def _reward(group: Sequence[Aggregate]) -> Estimate | None:
    return _mean([reward for a in group for reward in a.rewards])


def normalised_returns(agg: Aggregate) -> list[float]:
    """Each episode's R / (T r_max): as its row records it, or, for rows written before the
    column, from the suite's r_max and the entry's step limit ([] where either is unknown)."""
    if agg.normalised:
        return list(agg.normalised)
    suite = suite_for(agg.env_id)
    top = suite.max_step_reward(agg.env_id)
    limit = suite.step_limit(PlanSettings(
        env_id=agg.env_id, max_steps=int(agg.max_steps) if agg.max_steps else None))
    if not top or not limit:
        return []
    return [reward / (limit * top) for reward in agg.rewards]


def _normalised(group: Sequence[Aggregate]) -> Estimate | None:
    """The mean normalised return R / (T r_max), in %, t interval."""
    return _mean([100.0 * value for a in group for value in normalised_returns(a)])


def _first_top(agg: Aggregate) -> float | None:
    """The median first step at which an episode reached the task's top per-step reward,
    over the episodes that reached it (None: none did, or the suite states no r_max)."""
    top = suite_for(agg.env_id).max_step_reward(agg.env_id)
    steps = sorted(step for best, step in agg.best_steps if top and best >= top)
    if not steps:
        return None
    middle = len(steps) // 2
    return float(steps[middle]) if len(steps) % 2 else (steps[middle - 1] + steps[middle]) / 2


def terms_table(aggs: Sequence[Aggregate]) -> Table:
    """Mean steps per episode that each reward term (or stage) was on, per entry."""
    names = sorted({name for a in aggs for name in a.term_steps})
    columns = [Column("Method", None), Column("Env", None, group=True)]
    columns += [Column(name, None, 1) for name in names]
    entries = [(a.method, a.policy, a.reference,
                [a.env_id, *(a.term_steps.get(name) for name in names)])
               for a in aggs if a.term_steps]
    return Table("Mean steps per episode that each reward term (or stage) was on.",
                 columns, _rows(entries, lambda cells: (cells[0],)))


def _vs_expert(group: Sequence[Aggregate]) -> float | None:
    values = [a.vs_expert for a in group if a.vs_expert is not None]
    return 100.0 * sum(values) / len(values) if values else None


def _latency(group: Sequence[Aggregate]) -> Estimate | None:
    """The mean over episodes of each episode's mean inference latency, t interval."""
    return _mean([latency for a in group for latency in a.episode_latency_ms])


def _average(layout: Layout, groups: Sequence[Sequence[Aggregate]],
             cells: Sequence[Estimate]) -> Estimate:
    """The unweighted mean of the task columns. Its interval: for success, Wilson's of the
    pooled episodes (the average's own when the columns have equal episode counts, as a
    suite's protocol gives); for reward, the normal interval of the mean of independent
    column means."""
    value = sum(c.value for c in cells) / len(cells)
    episodes = sum(c.n for c in cells)
    if layout.metric == "success":
        pooled = _success([a for group in groups for a in group])
        return Estimate(value, episodes, pooled.low, pooled.high)
    variance = 0.0
    for group in groups:
        rewards = [r for a in group for r in a.rewards]
        if len(rewards) > 1:
            mean = sum(rewards) / len(rewards)
            variance += sum((r - mean) ** 2 for r in rewards) / (len(rewards) - 1) / len(rewards)
    half = Z975 * math.sqrt(variance) / len(cells)
    return Estimate(value, episodes, value - half, value + half)


# ------------------------------------------------------------------------ names and order

def short_names(labels: Mapping[str, str]) -> dict[str, str]:
    """Short names of full labels, given each label's policy: the policy's name where one
    label has it, else the policy's name with a letter per label (``diffusion-a``,
    ``diffusion-b``), in the given order."""
    by_policy: dict[str, list[str]] = {}
    for label, policy in labels.items():
        by_policy.setdefault(policy, []).append(label)
    names = {}
    for policy, members in by_policy.items():
        if len(members) == 1:
            names[members[0]] = policy
            continue
        for index, label in enumerate(members):
            letters = string.ascii_lowercase
            suffix = letters[index % 26] * (1 + index // 26)
            names[label] = f"{policy}-{suffix}"
    return names


def _rows(entries: list[tuple[str, str, bool, list[Cell]]],
          headline: Callable[[list[Cell]], tuple]) -> list[Row]:
    """Rows of (label, policy, reference, cells): methods first, then reference points,
    each sorted by ``headline`` (a sort key of the cells)."""
    # named in first-seen order, so that the tables of the same files agree on names
    names = short_names({label: policy for label, policy, _, _ in entries})
    entries = sorted(entries, key=lambda entry: (entry[2], headline(entry[3])))
    return [Row(names[label], label, reference, cells)
            for label, policy, reference, cells in entries]


def _by_method(aggs: Sequence[Aggregate]) -> dict[str, list[Aggregate]]:
    methods: dict[str, list[Aggregate]] = {}
    for agg in aggs:
        methods.setdefault(agg.method, []).append(agg)
    return methods


def _interval_note(metric: str) -> str:
    what = {"success": "success: Wilson score interval",
            "reward": "reward: Student t interval of the mean"}.get(
        metric, "reward: Student t interval of the mean; success: Wilson score interval")
    return ("Latency (ms): the mean over episodes of each episode's mean inference latency "
            f"(the run summary shows percentiles). Intervals are 95% ({what}; latency: t "
            "interval of the per-episode means); the HTML and CSV formats show them with "
            "the episode counts.")


def layout_table(layout: Layout, aggs: Sequence[Aggregate]) -> Table:
    """The table of a suite's ``layout``, of the aggregates whose env it covers."""
    columns = [Column("Method", None)]
    columns += [Column(title, HIGHER, layout.digits) for title, _ in layout.columns]
    if layout.average:
        columns.append(Column("Average", HIGHER, layout.digits))
    if layout.normalised:
        columns += [Column(f"{title.rsplit(' ', 1)[0]} norm. (%)", HIGHER, 1)
                    for title, _ in layout.columns]
    if layout.params:
        columns.append(Column("Params", LOWER, 0, count=True))
    columns.append(Column("Latency (ms)", LOWER, 1))
    covered = layout.env_ids()
    metric = _success if layout.metric == "success" else _reward
    entries = []
    for method, members in _by_method([a for a in aggs if a.env_id in covered]).items():
        groups = [[a for a in members if a.env_id in ids] for _, ids in layout.columns]
        cells: list[Cell] = [metric(group) if group else None for group in groups]
        if layout.average:
            complete = all(cell is not None for cell in cells)
            cells.append(_average(layout, groups, cells) if complete else None)
        if layout.normalised:
            cells += [_normalised(group) if group else None for group in groups]
        if layout.params:
            cells.append(next((a.policy_params for a in members if a.policy_params), None))
        cells.append(_latency(members))
        entries.append((method, members[0].policy, any(a.reference for a in members), cells))
    tasks = len(layout.columns)

    def headline(cells: list[Cell]) -> tuple:
        # the average where there is one, else the mean of the task cells present;
        # rows missing a task after complete ones
        values = [_number(cell) for cell in cells[:tasks]]
        present = [v for v in values if v is not None]
        score = _number(cells[tasks]) if layout.average else (
            sum(present) / len(present) if present else None)
        latency = _number(cells[-1])  # ties go to the faster method
        return (len(values) - len(present), -score if score is not None else math.inf,
                latency if latency is not None else math.inf)

    rows = _rows(entries, headline)
    return Table(layout.caption, columns, rows, [_interval_note(layout.metric)])


def runs_table(aggs: Sequence[Aggregate]) -> Table:
    """Every (method, env) entry; the normalised return and the return relative to the
    scripted expert's where some entry has them (suites that state r_max, files that hold
    the expert's rows)."""
    scores = any(normalised_returns(a) for a in aggs)
    relative = any(a.vs_expert is not None for a in aggs)
    columns = [Column("Method", None), Column("Env", None, group=True),
               Column("Episodes", None, 0),
               Column("Reward", HIGHER), Column("Success (%)", HIGHER, 1),
               Column("At end (%)", HIGHER, 1), Column("Latency (ms)", LOWER, 1)]
    firsts = [_first_top(a) for a in aggs]
    columns += [Column("Norm. return (%)", HIGHER, 1)] if scores else []
    columns += [Column("vs expert (%)", HIGHER, 1)] if relative else []
    columns += [Column("Top at (step)", LOWER, 0)] if any(f is not None for f in firsts) \
        else []
    entries = [(a.method, a.policy, a.reference,
                [a.env_id, a.episodes, _reward([a]), _success([a]),
                 None if a.success_at_end_rate is None else 100.0 * a.success_at_end_rate,
                 _latency([a])] + ([_normalised([a])] if scores else [])
                + ([_vs_expert([a])] if relative else [])
                + ([first] if any(f is not None for f in firsts) else []))
               for a, first in zip(aggs, firsts, strict=True)]

    def headline(cells: list[Cell]) -> tuple:
        success, reward, latency = _number(cells[3]), _number(cells[2]), _number(cells[5])
        return (cells[0], -(success if success is not None else -math.inf),
                -(reward if reward is not None else -math.inf),
                latency if latency is not None else math.inf)

    # the Env column groups the rows: the rows of one env compete with each other only
    return Table("Every evaluated (method, environment) pair. Success: reached at some "
                 "step; at end: holding at the last step.", columns,
                 _rows(entries, headline), [_interval_note("both")])


def training_notes(table: Table, aggs: Sequence[Aggregate], by_checkpoint: bool = False
                   ) -> Table:
    """``table`` with a note on how far each of its rows' checkpoints trained (the results'
    ``training``: steps, epochs, and whether its stopping rule says it converged), so that
    a row that did not converge says so wherever it is shown. ``aggs``: the aggregates the
    table shows (of its envs only); a row of several envs names each env's label. With
    ``by_checkpoint`` (tables whose rows are not the aggregates' methods: the reactivity
    tables), a note per checkpoint, named by its path. Each note once."""
    notes: list[str] = []
    if by_checkpoint:
        several = len({a.env_id for a in aggs}) > 1
        named = {(agg.checkpoint, agg.env_id): agg.training for agg in aggs if agg.training}
        notes = [f"Training of {path}" + (f" on {env}" if several else "") + f": {text}"
                 for (path, env), text in named.items()]
    else:
        labels: dict[str, dict[str, str]] = {}  # method -> env -> label
        for agg in aggs:
            if agg.training:
                labels.setdefault(agg.method, {})[agg.env_id] = agg.training
        for row in table.rows:
            envs = labels.get(row.method, {})
            if len(set(envs.values())) == 1:
                notes.append(f"Training of {row.name}: {next(iter(envs.values()))}")
            else:
                notes += [f"Training of {row.name} on {env}: {text}"
                          for env, text in envs.items()]
    notes = list(dict.fromkeys(notes))
    return dataclasses.replace(table, notes=[*table.notes, *notes]) if notes else table


def tables_for(aggs: Sequence[Aggregate], kind: str) -> list[Table]:
    """The tables of ``kind``: a layout's name, ``runs``, or ``auto`` (a table per suite
    layout that covers some results, then the runs table of the results none covers);
    each with its rows' training notes (``training_notes``, from the aggregates of the
    envs it covers)."""
    return [training_notes(table, shown) for table, shown in _tables_for(aggs, kind)]


def _tables_for(aggs: Sequence[Aggregate], kind: str) -> list[tuple[Table, list[Aggregate]]]:
    """Each table of ``kind`` with the aggregates of the envs it covers."""
    known = layouts()

    def covered(ids) -> list[Aggregate]:
        return [a for a in aggs if a.env_id in ids]

    if kind == "runs":
        return [(runs_table(aggs), list(aggs))]
    if kind == "terms":
        return [(terms_table(aggs), list(aggs))]
    if kind in known:
        return [(layout_table(known[kind], aggs), covered(known[kind].env_ids()))]
    if kind != "auto":
        raise ValueError(f"unknown table {kind!r}; choose one of {', '.join(table_names())}")
    chosen, ids_covered = [], set()
    for layout in known.values():
        ids = layout.env_ids()
        if any(a.env_id in ids for a in aggs):
            chosen.append((layout_table(layout, aggs), covered(ids)))
            ids_covered |= ids
    others = [a for a in aggs if a.env_id not in ids_covered]
    if others:
        chosen.append((runs_table(others), others))
    return chosen


# ------------------------------------------------------------------------------ rendering

def compact_count(value: float) -> str:
    """A parameter count in three significant figures: 835k, 14.6M, 2.00B."""
    for size, unit in ((1e9, "B"), (1e6, "M"), (1e3, "k")):
        if abs(value) >= size:
            scaled = value / size
            digits = 0 if scaled >= 100 else 1 if scaled >= 10 else 2
            return f"{scaled:.{digits}f}{unit}"
    return f"{value:.0f}"


def _text(cell: Cell, column: Column) -> str:
    value = cell.value if isinstance(cell, Estimate) else cell
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "--"
    if isinstance(value, str):
        return value
    if column.count:
        return compact_count(value)
    return f"{value:.{column.digits}f}"


def _label(row: Row) -> str:
    return row.name + (REFERENCE_MARK if row.reference else "")


def _cells(table: Table, bold: Callable[[str], str], escape: Callable[[str], str],
           intervals: bool = False):
    """Each row's texts, the method's short name first, the bests bold; with ``intervals``
    each estimate's 95% interval after it."""
    for row in table.rows:
        texts = [escape(_label(row))]
        for cell, column, best in zip(row.cells, table.columns[1:], table.bests(row),
                                      strict=True):
            text = escape(_text(cell, column))
            if best is not None and not row.reference and _number(cell) == best:
                text = bold(text)
            if intervals and isinstance(cell, Estimate) and cell.low is not None:
                text += f" [{cell.low:.{column.digits}f}, {cell.high:.{column.digits}f}]"
            texts.append(text)
        yield texts


def _footnotes(table: Table) -> list[tuple[str, str]]:
    """(short name, what it stands for) of the table's legend, then the reference mark."""
    notes = table.legend()
    if any(row.reference for row in table.rows):
        notes.append((REFERENCE_MARK, REFERENCE_NOTE))
    return notes


_MD_SPECIAL = {"&": "&amp;", "<": "&lt;", "|": "\\|", "\n": " ", "\r": " "}


def md_escape(text: str) -> str:
    """Free text (a policy name, an env id) for a Markdown table cell or list item: "<"
    and "&" as entities, so a name opens no tag, comment or entity in a page that renders
    the Markdown (a ">" alone opens nothing: ">200" stays as it reads); "|" escaped, so it
    ends no cell; line breaks as spaces, so it starts no block of its own; other control
    characters as U+FFFD (``summary.printable``), so none reaches a terminal."""
    return printable("".join(_MD_SPECIAL.get(char, char) for char in text))


def md_code(text: str) -> str:
    """``text`` as a Markdown code span (shown verbatim, no tag or entity in it read as
    such) that no backtick in it can close: fenced by one backtick more than its longest
    run of them (CommonMark, "Code spans")."""
    text = printable(text.replace("\r", " ").replace("\n", " "))
    fence = "`" * (1 + max((len(run) for run in re.findall("`+", text)), default=0))
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def md_comment(text: str) -> str:
    """``text`` in an HTML comment it cannot close: with no ">" in it, neither "-->" nor
    "--!>" can occur (entities are not read in a comment, so "&gt;" shows as itself)."""
    return "<!-- " + printable(text.replace(">", "&gt;").replace("\n", " ")) + " -->"


def to_markdown(table: Table, intervals: bool = False) -> str:
    """A GitHub table; ``intervals``: each estimate's 95% interval after it. Every text
    from the results (names, env ids) is escaped (``md_escape``)."""
    lines = [md_comment(table.caption),
             "| " + " | ".join(md_escape(c.title) for c in table.columns) + " |",
             "|" + "|".join("---" if i == 0 or c.group else "---:"
                            for i, c in enumerate(table.columns)) + "|"]
    for cells in _cells(table, lambda t: f"**{t}**", md_escape, intervals):
        lines.append("| " + " | ".join(cells) + " |")
    notes = _footnotes(table)
    if notes or table.notes:
        lines.append("")
    lines += [f"- {md_code(name)}: {md_escape(meaning)}" for name, meaning in notes]
    lines += [f"- {md_escape(note)}" for note in table.notes]
    return "\n".join(lines) + "\n"


_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                  "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                  "^": r"\textasciicircum{}", REFERENCE_MARK: r"\textsuperscript{\dag}"}


def latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(char, char) for char in text)


def _header_lines(title: str, width: int = 8) -> list[str]:
    """A column title broken into lines of about ``width`` characters, at spaces."""
    lines: list[str] = []
    for word in title.split():
        if lines and len(lines[-1]) + 1 + len(word) <= width:
            lines[-1] += " " + word
        else:
            lines.append(word)
    return lines


def to_latex(table: Table) -> str:
    """A booktabs ``table`` environment (needs ``\\usepackage{booktabs,graphicx}``) that
    fits an article column: short method names, titles stacked on lines, a group column
    (Env) as rows of its own, the legend below; a table still wider than the column (many
    task columns) is scaled down to it."""
    grouped = [i for i, column in enumerate(table.columns) if column.group]
    shown = [i for i in range(len(table.columns)) if i not in grouped]
    spec = "l" + "r" * (len(shown) - 1)

    def header(column: Column) -> str:
        lines = [latex_escape(line) for line in _header_lines(column.title)]
        if len(lines) == 1:
            return lines[0]
        return r"\begin{tabular}[b]{@{}c@{}}" + r"\\".join(lines) + r"\end{tabular}"

    size = r"\small" if len(shown) <= 5 else r"\footnotesize"
    lines = [r"\begin{table}[t]", r"\centering", size, r"\setlength{\tabcolsep}{4pt}",
             rf"\caption{{{latex_escape(table.caption)}}}",
             # set in a box first: scaled down to the column only if still wider than it
             rf"\sbox0{{\begin{{tabular}}{{{spec}}}",
             r"\toprule", " & ".join(header(table.columns[i]) for i in shown) + r" \\",
             r"\midrule"]
    previous: tuple[bool, tuple] | None = None
    for row, texts in zip(table.rows, _cells(table, lambda t: rf"\textbf{{{t}}}",
                                             latex_escape), strict=True):
        group = tuple(texts[i] for i in grouped)
        if previous is not None and row.reference != previous[0]:
            lines.append(r"\midrule")  # the reference points, after the methods
        if grouped and (previous is None or group != previous[1]):
            lines.append(rf"\multicolumn{{{len(shown)}}}{{@{{}}l}}{{\textit{{"
                         rf"{', '.join(group)}}}}} \\")
        previous = (row.reference, group)
        lines.append(" & ".join(texts[i] for i in shown) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}}%",
              r"\ifdim\wd0>\linewidth\resizebox{\linewidth}{!}{\usebox0}\else\usebox0\fi"]
    notes = [rf"\textit{{{latex_escape(name)}}}: {latex_escape(meaning)}."
             for name, meaning in _footnotes(table)] + [latex_escape(n) for n in table.notes]
    if notes:
        lines += [r"\par\smallskip", r"{\footnotesize\raggedright\sloppy", *notes, r"\par}"]
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"


# What a spreadsheet reads as the start of a formula in a cell (OWASP, "CSV Injection"):
# a text cell beginning with one of them gets a "'" before it, shown as text.
FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def csv_text(text: str) -> str:
    """A text cell of a CSV table, that no spreadsheet runs as a formula. Numbers are
    written by ``to_csv`` itself and never pass here: a negative value stays a number."""
    return "'" + text if text.startswith(FORMULA_START) else text


def to_csv(table: Table) -> str:
    """Values at their column's digits; the full settings and the reference mark in columns
    of their own; each estimate's n and interval beside it. Text cells (names, settings,
    env ids, titles) are escaped (``csv_text``); numbers are not text."""
    lines = []
    estimated = [any(isinstance(row.cells[index], Estimate) for row in table.rows)
                 for index in range(len(table.columns) - 1)]  # columns with intervals
    header = [table.columns[0].title, "Settings", "Reference"]
    for column, has_interval in zip(table.columns[1:], estimated, strict=True):
        header.append(column.title)
        if has_interval:
            header += [f"{column.title} n", f"{column.title} 95% low",
                       f"{column.title} 95% high"]
    lines.append(csv_line(csv_text(title) for title in header))
    for row in table.rows:
        values = [csv_text(row.name), csv_text(row.method), int(row.reference)]
        for cell, column, has_interval in zip(row.cells, table.columns[1:], estimated,
                                              strict=True):
            number = _number(cell)
            values.append(csv_text(cell) if isinstance(cell, str) else "" if number is None
                          else f"{number:.{column.digits}f}")
            if has_interval:
                if isinstance(cell, Estimate) and cell.low is not None:
                    values += [cell.n, f"{cell.low:.{column.digits}f}",
                               f"{cell.high:.{column.digits}f}"]
                else:
                    values += ["", "", ""]
        lines.append(csv_line(values))
    return "".join(lines)


def to_html(table: Table) -> str:
    """A table of the page (``html_page``): data-v holds each cell's number for sorting;
    each estimate shows its interval and n below the value."""
    first = {HIGHER: "desc", LOWER: "asc", None: "asc"}
    head = "".join(
        f'<th scope="col" data-first="{first[c.better]}"'
        f'{" class=num" if i else ""}><button type="button">{html.escape(c.title)}'
        f'</button></th>' for i, c in enumerate(table.columns))
    bodies = []
    for reference in (False, True):
        lines = []
        for row in (r for r in table.rows if r.reference == reference):
            mark = '<span class="ref">ref</span>' if row.reference else ""
            tds = [f'<th scope="row" data-v="{html.escape(row.name)}" '
                   f'title="{html.escape(row.method)}">{html.escape(row.name)}{mark}</th>']
            for cell, column, best in zip(row.cells, table.columns[1:], table.bests(row),
                                          strict=True):
                number = _number(cell)
                text = html.escape(_text(cell, column))
                if best is not None and not row.reference and number == best:
                    text = f"<strong>{text}</strong>"
                if isinstance(cell, Estimate) and cell.low is not None:
                    text += (f'<small class="ci">[{cell.low:.{column.digits}f}, '
                             f"{cell.high:.{column.digits}f}] n={cell.n}</small>")
                elif isinstance(cell, int | float) and column.count:
                    text = f'<span title="{cell:,.0f}">{text}</span>'
                value = "" if number is None else repr(number)
                if isinstance(cell, str):
                    value = html.escape(cell)
                kind = "" if isinstance(cell, str) else ' class="num"'
                tds.append(f'<td{kind} data-v="{value}">{text}</td>')
            lines.append("      <tr>" + "".join(tds) + "</tr>")
        if lines:
            kind = "references" if reference else "methods"
            bodies.append(f'    <tbody class="{kind}">\n' + "\n".join(lines) + "\n    </tbody>")
    legend = "".join(f"<li><code>{html.escape(name)}</code>: {html.escape(meaning)}</li>"
                     for name, meaning in _footnotes(table))
    notes = "".join(f"<p class=note>{html.escape(note)}</p>" for note in table.notes)
    return (f'<table class="board">\n  <caption>{html.escape(table.caption)}</caption>\n'
            f"  <thead><tr>{head}</tr></thead>\n" + "\n".join(bodies) + "\n</table>\n"
            + (f'<ul class="legend">{legend}</ul>\n' if legend else "") + notes)


RENDERERS = {"md": to_markdown, "latex": to_latex, "html": to_html, "csv": to_csv}


def render(tables: Sequence[Table], fmt: str, intervals: bool = False) -> str:
    """The tables in ``fmt`` (html: the tables alone; ``html_page`` makes the page);
    ``intervals``: markdown cells carry their 95% intervals too (the other formats always
    show them, except LaTeX)."""
    if intervals and fmt == "md":
        return "\n".join(to_markdown(table, intervals=True) for table in tables)
    return "\n".join(RENDERERS[fmt](table) for table in tables)


def score_column(rows: Sequence[Mapping[str, str]]) -> tuple[str, bool]:
    """The score of the rows: ("success", True), ("normalised_return", False) or
    ("cumulative_reward", False) (reactivity.py's docstring says when)."""
    success_envs = {env_id for layout in layouts().values() if layout.metric == "success"
                    for env_id in layout.env_ids()}
    if rows and all(row["env_id"] in success_envs for row in rows):
        return "success", True
    if rows and all(row.get("normalised_return") for row in rows if not row.get("error")):
        return "normalised_return", False
    return "cumulative_reward", False


def read(paths: Sequence[str | Path]) -> list[Mapping[str, str]]:
    """The result files' rows, the newest row of each episode; every row with the seed,
    success and steps the tables count (``results.FILLED``)."""
    rows = []
    for path in paths:
        rows.extend(read_rows(path, filled=FILLED))
    return latest_rows(rows)


def load(paths: Sequence[str | Path]) -> list[Aggregate]:
    """The aggregates of the result files' rows, the newest row of each episode."""
    return aggregate(read(paths))


# ---------------------------------------------------------------------------------- page

def _distinct(rows: Sequence[Mapping[str, str]], column: str) -> str:
    values = sorted({row.get(column) or "" for row in rows} - {""})
    return ", ".join(values) if values else "not recorded"


def provenance_lines(rows: Sequence[Mapping[str, str]], sources: Sequence[str | Path],
                     now: datetime | None = None) -> list[str]:
    """Where a page's numbers come from: the generating package and machine, then what the
    result rows record of the runs behind them."""
    now = now or datetime.now(timezone.utc)
    here = provenance("")
    commit = here["git_commit"] or "unknown"
    finished = sorted(row["finished_at"] for row in rows if row.get("finished_at"))
    span = f"{finished[0]} to {finished[-1]}" if finished else "not recorded"
    names = ", ".join(Path(source).name for source in sources)
    return [
        f"Generated {now:%Y-%m-%d %H:%M} UTC by reactvla-bench {here['package_version']} "
        f"(commit {commit}) on {platform.system()} {platform.machine()}, Python "
        f"{here['python_version']}.",
        f"Results: {len(rows)} episodes from {names}, finished {span}.",
        f"Runs: reactvla-bench {_distinct(rows, 'package_version')} (commits "
        f"{_distinct(rows, 'git_commit')}); MuJoCo {_distinct(rows, 'mujoco_version')}; "
        f"torch {_distinct(rows, 'torch_version')}; Python {_distinct(rows, 'python_version')}; "
        f"device {_distinct(rows, 'device')}; host {_distinct(rows, 'host')}.",
    ]


def plot_png(aggs: Sequence[Aggregate]) -> bytes:
    """The plot (``plot``) as PNG bytes."""
    buffer = io.BytesIO()
    plot(aggs, buffer)
    return buffer.getvalue()


_PAGE_CSS = """
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; color: #1d2125;
       max-width: 72rem; margin: 2rem auto; padding: 0 1rem; }
h1 { font-size: 1.5rem; margin-bottom: .2rem; }
table.board { border-collapse: collapse; margin: 1.5rem 0 .4rem; min-width: 60%; }
table.board caption { caption-side: top; text-align: left; font-weight: 600; padding: .4rem 0; }
table.board th, table.board td { border: 1px solid #c9ced4; padding: .35rem .6rem;
                                 vertical-align: top; }
table.board thead th { background: #eef1f4; position: sticky; top: 0; }
table.board thead th button { all: unset; cursor: pointer; font-weight: 600; }
table.board thead th[aria-sort=ascending] button::after { content: " \\25B2"; }
table.board thead th[aria-sort=descending] button::after { content: " \\25BC"; }
table.board tbody th { text-align: left; font-weight: 500; white-space: nowrap; }
table.board .num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
table.board tbody.references { color: #5d6670; font-style: italic; background: #fafafa; }
table.board tbody.references tr:first-child > * { border-top: 2px solid #8a939c; }
table.board .ci { display: block; font-size: .75em; color: #6b747d; font-style: normal; }
table.board .ref { font-size: .7em; margin-left: .4em; padding: 0 .3em; border: 1px solid;
                   border-radius: .3em; font-style: normal; }
ul.legend, p.note { font-size: .85rem; color: #3c444c; margin: .2rem 0; }
figure { margin: 2rem 0; } figure img { max-width: 100%; border: 1px solid #e1e4e8; }
footer { margin-top: 2.5rem; padding-top: .8rem; border-top: 1px solid #c9ced4;
         font-size: .8rem; color: #5d6670; }
"""

# Sorts each tbody of a table by the clicked column (data-v: numbers numerically, the rest
# as text, missing values last), first in the column's better direction, then reversed.
_PAGE_JS = """
function cellValue(row, index) { return row.children[index].dataset.v; }
function compareRows(a, b, index, ascending) {
  const x = cellValue(a, index), y = cellValue(b, index);
  const missingX = x === undefined || x === "", missingY = y === undefined || y === "";
  if (missingX || missingY) return missingX - missingY;
  const nx = Number(x), ny = Number(y);
  const order = (!isNaN(nx) && !isNaN(ny)) ? nx - ny : x.localeCompare(y);
  return ascending ? order : -order;
}
document.querySelectorAll("table.board").forEach(function (table) {
  const headers = table.querySelectorAll("thead th");
  headers.forEach(function (th, index) {
    th.addEventListener("click", function () {
      const current = th.getAttribute("aria-sort");
      const ascending = current ? current === "descending" : th.dataset.first === "asc";
      headers.forEach(function (other) { other.removeAttribute("aria-sort"); });
      th.setAttribute("aria-sort", ascending ? "ascending" : "descending");
      table.querySelectorAll("tbody").forEach(function (body) {
        Array.from(body.rows)
          .sort(function (a, b) { return compareRows(a, b, index, ascending); })
          .forEach(function (row) { body.appendChild(row); });
      });
    });
  });
});
"""


def html_page(tables: Sequence[Table], *, title: str, plot: bytes | None,
              provenance: Sequence[str]) -> str:
    """One self-contained HTML page: the tables (sortable by clicking a column's title),
    the plot inlined as a PNG, and a provenance footer. Nothing is fetched."""
    figure = ""
    if plot:
        data = base64.b64encode(plot).decode("ascii")
        figure = (f'<figure><img id="plot" alt="success or reward against inference latency" '
                  f'src="data:image/png;base64,{data}"><figcaption>Success or reward '
                  f"against inference latency (log scale), a point per method and "
                  f"environment.</figcaption></figure>")
    footer = "".join(f"<p>{html.escape(line)}</p>" for line in provenance)
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<title>{html.escape(title)}</title>\n<style>{_PAGE_CSS}</style>\n</head>\n"
            f"<body>\n<h1>{html.escape(title)}</h1>\n<p class=note>Rows are sorted by the "
            "headline metric; click a column's title to sort by it. Bold: the best method "
            "of a column.</p>\n" + "\n".join(to_html(table) for table in tables)
            + figure + f"\n<footer>{footer}</footer>\n<script>{_PAGE_JS}</script>\n"
            "</body>\n</html>\n")


# ---------------------------------------------------------------------------------- plot

def plain_text(texts) -> None:
    """Matplotlib ``Text`` artists drawn as the characters they hold: a name from the
    results with "$" in it (``$\\frac{1}{$``) is not mathtext, which fails to parse or
    renders something else, and never LaTeX where a user's matplotlibrc turns usetex on."""
    for text in texts:
        text.set_usetex(False)
        text.set_parse_math(False)


def plot(aggs: Sequence[Aggregate], path: str | Path | io.BytesIO) -> None:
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
        label = agg.method + (REFERENCE_MARK if agg.reference else "")
        if agg.env_id in success_panels:
            panels.setdefault(success_panels[agg.env_id], []).append(
                (label, agg.latency_ms_mean, 100.0 * agg.success_rate))
        else:
            panels.setdefault(f"{agg.env_id} reward", []).append(
                (label, agg.latency_ms_mean, agg.reward_mean))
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
        plain_text([axis.set_ylabel(title)])  # the env's id, as the files name it
        if title.endswith("success (%)"):
            axis.set_ylim(-3, 103)  # a rate: the whole 0 to 100 % axis
        axis.grid(True, alpha=0.3)
    for axis in flat[len(panels):]:
        axis.set_visible(False)
    # one legend for all panels, below them: long method names never squeeze the axes
    handles = {label: handle for axis in flat
               for handle, label in zip(*axis.get_legend_handles_labels(), strict=True)}
    legend = figure.legend(handles.values(), handles.keys(), loc="lower center", fontsize=8,
                           ncol=min(2, len(handles)), frameon=False)
    plain_text(legend.get_texts())  # method labels: names from the files
    legend_rows = math.ceil(len(handles) / 2)
    figure.tight_layout(rect=(0, min(0.5, 0.06 * legend_rows / rows), 1, 1))
    figure.savefig(path, dpi=120, format="png" if isinstance(path, io.BytesIO) else None)
    plt.close(figure)
