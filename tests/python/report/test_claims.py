"""The paper's qualitative claims as rules (mate.report.claims): each holds on the paper's own
table, each can fail, and a claim is decided as soon as its rows decide it (holds / fails), open
before, not run with no row judged; `mate report --compare` prints them and results.json holds them."""

from __future__ import annotations

import json

import pytest
from test_report import make_grid

from mate.config.table1 import TABLE1_ROWS, find_row
from mate.report.claims import ALL, CLAIMS, claims_table, judge, judge_all
from mate.report.tables import PAPER_TABLE, published_claim_inputs, read_paper_table, write_report

BY_NAME = {c.name: c for c in CLAIMS}


def _published():
    return published_claim_inputs(read_paper_table(PAPER_TABLE))


def _key(test_task: str) -> tuple[str, str]:
    row = find_row(test_task)
    return row.train_task, row.test_task


def _with(values, test_task: str, **iqms: float):
    """`values` with the IQMs of one row replaced (`fine_tune=` for fine-tune)."""
    out = {k: dict(v) for k, v in values.items()}
    for m, v in iqms.items():
        m = m.replace("_", "-")
        out[_key(test_task)][m] = (v, out[_key(test_task)][m][1])
    return out


@pytest.mark.parametrize("claim", CLAIMS, ids=lambda c: c.name)
def test_every_claim_holds_on_the_published_table(claim):
    values, bold = _published()
    verdict = judge(claim, values, bold)
    assert verdict.state == "holds", verdict
    assert not verdict.missing and len(verdict.agree) >= verdict.needed >= 1


def test_claim_rows_are_table1_rows_and_names_unique():
    keys = {(r.train_task, r.test_task) for r in TABLE1_ROWS}
    _, bold = _published()
    assert len(BY_NAME) == len(CLAIMS)
    for claim in CLAIMS:
        assert set(claim.rows(bold)) <= keys and claim.rows(bold), claim.name
        assert set(claim.methods) <= set(ALL)


def test_the_negative_transfer_claim_fails_when_fine_tune_catches_up():
    values, bold = _published()
    claim = BY_NAME["negative-transfer-wide"]
    assert judge(claim, _with(values, "rware-wide-onesided", fine_tune=12.39), bold).state == "fails"  # a tie is no transfer gap
    assert judge(claim, _with(values, "rware-wide-onesided", cen_mate=12.4), bold).state == "fails"


def test_a_three_of_four_claim_is_open_until_its_rows_decide_it():
    values, bold = _published()
    claim = BY_NAME["mate-ahead-bpush"]  # 3 of the 4 BPUSH rows needed
    medium, large = _key("bpush-medium-2ag"), _key("bpush-large-2ag")
    one = {medium: values[medium]}
    v = judge(claim, one, bold)
    assert (v.state, v.agree, len(v.missing), v.needed) == ("open", (medium,), 3, 3)
    assert "1 of 4 rows agree, 3 not run" in v.text()
    # two rows where a baseline leads: at most 2 of 4 can agree, the claim fails with rows not run
    beaten = _with(values, "bpush-medium-2ag", fine_tune=9.0)
    beaten = _with(beaten, "bpush-large-2ag", scratch=9.0)
    v = judge(claim, {medium: beaten[medium], large: beaten[large]}, bold)
    assert v.state == "fails" and set(v.disagree) == {medium, large} and "not in bpush-medium-2ag, bpush-large-2ag" in v.text()
    assert judge(claim, {}, bold).state == "not run"


def test_a_row_missing_a_method_the_claim_reads_is_not_judged():
    values, bold = _published()
    claim = BY_NAME["pretraining-hurts-corridor"]  # reads scratch and fine-tune
    partial = {k: {m: v for m, v in row.items() if m != "fine-tune"} for k, row in values.items()}
    assert judge(claim, partial, bold).state == "not run"
    nan = _with(values, "rware-corridor-2ag", fine_tune=float("nan"))
    v = judge(claim, nan, bold)
    assert v.missing == (_key("rware-corridor-2ag"),) and v.state == "open"
    # the other rows' methods do not matter
    assert judge(claim, {k: {"scratch": v["scratch"], "fine-tune": v["fine-tune"]} for k, v in values.items()}, bold).state == "holds"


def test_almost_all_needs_three_quarters_of_the_rows():
    values, bold = _published()
    claim = BY_NAME["mix-over-ind"]
    assert judge(claim, values, bold).needed == 14  # of 18; the paper's own table: 15 agree
    worse = values
    for test in ("rware-small-2ag", "rware-small-4ag"):  # 15 -> 13 agree: fails
        worse = _with(worse, test, mix_mate=-1e3)
    assert judge(claim, worse, bold).state == "fails"


def test_the_bold_claim_reads_its_rows_from_the_published_marks():
    values, bold = _published()
    claim = BY_NAME["mate-where-paper-bolds-it"]
    rows = claim.rows(bold)
    assert _key("bpush-medium-2ag") in rows and _key("rware-small-2ag") not in rows  # fine-tune is bold there
    assert claim.rows({k: {"fine-tune", *b} for k, b in bold.items()}) == []
    assert judge(claim, _with(values, "bpush-large-2ag", fine_tune=5.0), bold).state == "fails"


def test_the_report_prints_the_claims_on_the_published_table_and_ours(tmp_path):
    root = make_grid(tmp_path / "grid", seeds=(0, 1, 2))  # two LBF rows; scratch far below the rest in both
    md = write_report([root], tmp_path / "rep", n_resamples=100, compare="paper").read_text()
    assert "### The paper's claims" in md
    line = next(x for x in md.splitlines() if x.startswith("| `no-gain-lbf`"))
    assert line.count("**holds**") == 1 and line.count("**fails**") == 2  # the published table; ours, both measures
    claims = json.loads((tmp_path / "rep" / "results.json").read_text())["claims"]["paper"]
    ours = claims["no-gain-lbf"]["ours, final window"]
    assert ours["state"] == "fails" and set(ours["disagree"]) == {"lbf-10x10-2p-2f-coop", "lbf-15x15-2p-4f"}
    assert len(ours["missing"]) == 4 and ours["needed"] == 6
    assert claims["negative-transfer-wide"]["ours, final window"]["state"] == "not run"
    assert {v["the published table"]["state"] for v in claims.values()} == {"holds"}


def test_claims_table_has_one_line_per_claim():
    values, bold = _published()
    text = claims_table([("paper", values)], bold)
    assert len(text.splitlines()) == 2 + len(CLAIMS)
    assert judge_all([("paper", values)], bold).keys() == BY_NAME.keys()
