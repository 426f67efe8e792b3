"""The paper's qualitative claims about its Table 1 (Sec. 5.2), each a rule over a table of IQMs.

A claim names the Table-1 rows it is about and a test of one row (on the IQMs and stds as
printed, :mod:`mate.report.marks`), and how many of its rows must pass: the paper says "in three
out of four", "in most" or "in almost all". Every claim holds on the paper's own table (a test
checks it), so a claim that fails on ours is a finding about our runs, not about the rule.

A claim is judged as far as rows are run: it *holds* once enough rows pass, *fails* once too
many fail for the rest to save it, and is *open* until then (docs/evaluation.md, "The paper's
claims").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from mate.config.table1 import TABLE1_ROWS, find_row
from mate.report.marks import best_set, bold_set, printed

__all__ = ["CLAIMS", "Claim", "Verdict", "claims_table", "judge", "judge_all"]

RowKey = tuple[str, str]
"""(training task, testing task) of a Table-1 row."""
Values = dict[str, tuple[float, float]]
"""method -> (IQM, std) of one row."""
Table = dict[RowKey, Values]

BASELINES = ("scratch", "fine-tune")
MATE = ("ind-mate", "cen-mate", "mix-mate")
ALL = (*BASELINES, *MATE)


def _rows(*test_tasks: str) -> Callable[[Bold], list[RowKey]]:
    keys = [(r.train_task, r.test_task) for r in map(find_row, test_tasks)]
    return lambda _bold: keys


def _block(block: str) -> Callable[[Bold], list[RowKey]]:
    keys = [(r.train_task, r.test_task) for r in TABLE1_ROWS if r.block == block]
    return lambda _bold: keys


Bold = dict[RowKey, set[str]]
"""The published bold marks per row (transcribed: they cannot be re-derived from the numbers)."""


def _paper_bolds_mate_not_fine_tune(bold: Bold) -> list[RowKey]:
    """The rows where the paper bolds a MATE method and not fine-tune."""
    return [
        (r.train_task, r.test_task)
        for r in TABLE1_ROWS
        if (b := bold.get((r.train_task, r.test_task), set())) & set(MATE) and "fine-tune" not in b
    ]


def _p(values: Values, method: str) -> float:
    return printed(values[method][0])


def _within_std(values: Values, a: str, b: str) -> bool:
    """The one-std intervals of `a` and `b` overlap (as printed)."""
    return abs(_p(values, a) - _p(values, b)) <= printed(values[a][1]) + printed(values[b][1]) + 1e-9


@dataclass(frozen=True)
class Claim:
    """One qualitative claim of the paper about Table 1."""

    name: str
    says: str
    """The claim, in our words, with the paper's section."""
    rows: Callable[[Bold], list[RowKey]]
    """The rows it is about, given the published bold marks (one claim is about them)."""
    methods: tuple[str, ...]
    """The methods a row needs before it can be judged."""
    test: Callable[[Values], bool]
    """Whether one row (all of `methods` present) agrees with the claim."""
    needed: Callable[[int], int] = field(default=lambda n: n)  # all of them
    """How many of `n` rows must agree (all, unless the paper says "most" or "in three out of four")."""
    quorum: str = "all"
    """`needed` in words."""


def _most(n: int) -> int:
    return n // 2 + 1


def _three_quarters(n: int) -> int:
    return math.ceil(0.75 * n)


CLAIMS: tuple[Claim, ...] = (
    Claim(
        "pretraining-helps-rware",
        "RWARE: in the small warehouses and wide-both, every fine-tuned method (with or without MATE) ends above "
        "training from scratch (Sec. 5.2, RWARE)",
        _rows("rware-small-2ag", "rware-small-4ag", "rware-wide-both"),
        ALL,
        lambda v: all(_p(v, m) > _p(v, "scratch") for m in ("fine-tune", *MATE)),
    ),
    Claim(
        "pretraining-hurts-corridor",
        "RWARE corridors: the training phase hurts, scratch ends above fine-tune (Sec. 5.2, RWARE)",
        _rows("rware-corridor-2ag", "rware-corridor-4ag"),
        BASELINES,
        lambda v: _p(v, "scratch") > _p(v, "fine-tune"),
    ),
    Claim(
        "negative-transfer-wide",
        "rware-wide-both -> rware-wide-onesided is negative transfer: scratch ends above fine-tune and every MATE "
        "(Table 1: 12.39 against at most 3.08)",
        _rows("rware-wide-onesided"),
        ALL,
        lambda v: all(_p(v, "scratch") > _p(v, m) for m in ("fine-tune", *MATE)),
    ),
    Claim(
        "cen-mate-best-rware",
        "RWARE: Cen-MATE is the best MATE paradigm in most tasks (partial observability; Sec. 5.2)",
        _block("rware"),
        MATE,
        lambda v: "cen-mate" in best_set({m: v[m][0] for m in MATE}),
        _most,
        "most",
    ),
    Claim(
        "no-gain-mpe",
        "MPE: no method differs from scratch by more than their two stds (no significant benefit of the training phase; Sec. 5.2, MPE)",
        _block("mpe"),
        ALL,
        lambda v: all(_within_std(v, m, "scratch") for m in ("fine-tune", *MATE)),
    ),
    Claim(
        "mate-ahead-bpush",
        "BPUSH: the best MATE method ends above both baselines in three of the four rows (Sec. 5.2, BPUSH)",
        _block("bpush"),
        ALL,
        lambda v: max(_p(v, m) for m in MATE) > max(_p(v, m) for m in BASELINES),
        _three_quarters,
        "3 of 4",
    ),
    Claim(
        "mix-mate-best-bpush",
        "BPUSH: Mix-MATE has the highest IQM (ties included) in every row (Sec. 5.2, BPUSH)",
        _block("bpush"),
        ALL,
        lambda v: "mix-mate" in best_set({m: v[m][0] for m in ALL}),
    ),
    Claim(
        "no-gain-lbf",
        "LBF: scratch is in the bold set of every row (no method above it by more than one std; Sec. 5.2, LBF)",
        _block("lbf"),
        ALL,
        lambda v: "scratch" in bold_set({m: v[m] for m in ALL}),
    ),
    Claim(
        "penalty-transfer-lbf",
        "LBF with a penalty: the training phase hurts, scratch ends above fine-tune (Sec. 5.2, LBF)",
        _rows("lbf-15x15-2p-2f-pen", "lbf-15x15-4p-4f-pen"),
        BASELINES,
        lambda v: _p(v, "scratch") > _p(v, "fine-tune"),
    ),
    Claim(
        "mix-over-ind",
        "Mix-MATE ends at or above Ind-MATE in almost all rows (Sec. 5.2, summary; here: three quarters)",
        lambda _bold: [(r.train_task, r.test_task) for r in TABLE1_ROWS],
        ("ind-mate", "mix-mate"),
        lambda v: _p(v, "mix-mate") >= _p(v, "ind-mate"),
        _three_quarters,
        "3 of 4",
    ),
    Claim(
        "mate-where-paper-bolds-it",
        "Where the paper bolds a MATE method and not fine-tune, the best MATE method ends at or above fine-tune",
        _paper_bolds_mate_not_fine_tune,
        ("fine-tune", *MATE),
        lambda v: max(_p(v, m) for m in MATE) >= _p(v, "fine-tune"),
    ),
)
"""The claims, in the order of the paper's Sec. 5.2."""


@dataclass(frozen=True)
class Verdict:
    """A claim judged on one table."""

    state: str
    """`holds`, `fails`, `open` (neither decided yet) or `not run` (no row judged)."""
    agree: tuple[RowKey, ...]
    disagree: tuple[RowKey, ...]
    missing: tuple[RowKey, ...]
    needed: int

    def text(self) -> str:
        n = len(self.agree) + len(self.disagree) + len(self.missing)
        counts = f"{len(self.agree)} of {n} rows agree"
        if self.missing and self.state != "not run":
            counts += f", {len(self.missing)} not run"
        if self.disagree:
            counts += "; not in " + ", ".join(test for _, test in self.disagree)
        return f"**{self.state}**" + ("" if self.state == "not run" else f" ({counts}; {self.needed} needed)")


def judge(claim: Claim, table: Table, bold: Bold) -> Verdict:
    """`claim` on `table` (`bold`: the published bold marks, which one claim is about)."""
    rows = claim.rows(bold)
    agree, disagree, missing = [], [], []
    for key in rows:
        values = {m: v for m, v in table.get(key, {}).items() if not math.isnan(v[0])}
        if not all(m in values for m in claim.methods):
            missing.append(key)
        elif claim.test(values):
            agree.append(key)
        else:
            disagree.append(key)
    needed = claim.needed(len(rows))
    if not agree and not disagree:
        state = "not run"
    elif len(agree) >= needed:
        state = "holds"
    elif len(disagree) > len(rows) - needed:
        state = "fails"
    else:
        state = "open"
    return Verdict(state, tuple(agree), tuple(disagree), tuple(missing), needed)


def claims_table(columns: Sequence[tuple[str, Table]], bold: Bold) -> str:
    """A markdown table: each claim judged on each of `columns` (heading, table; the published
    table among them, to show the rule reads the paper as the paper reads itself). `bold`: the
    paper's bold marks per row."""
    lines = [
        "| claim | the paper says | " + " | ".join(h for h, _ in columns) + " |",
        "| --- | --- | " + " | ".join("---" for _ in columns) + " |",
    ]
    for claim in CLAIMS:
        cells = [judge(claim, t, bold).text() for _, t in columns]
        lines.append(f"| `{claim.name}` | {claim.says} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def judge_all(columns: Sequence[tuple[str, Table]], bold: Bold) -> dict[str, dict[str, dict[str, object]]]:
    """Every claim on every column, as results.json holds them: claim -> heading -> its state
    and the testing tasks of the rows that agree, disagree and were not run."""
    out: dict[str, dict[str, dict[str, object]]] = {}
    for claim in CLAIMS:
        out[claim.name] = {}
        for heading, table in columns:
            v = judge(claim, table, bold)
            out[claim.name][heading] = {
                "state": v.state,
                "needed": v.needed,
                **{
                    what: [test for _, test in keys]
                    for what, keys in (("agree", v.agree), ("disagree", v.disagree), ("missing", v.missing))
                },
            }
    return out
