"""The measurement report: one self-contained HTML file, from the API and ``analyze --report``."""

import dataclasses
import math
import re
from html import escape
from html.parser import HTMLParser

import pytest

from napari_mems_kin import InputError, __version__, analyze, simulate
from napari_mems_kin.cli import main
from napari_mems_kin.results.report import report_html, write_report
from napari_mems_kin.results.result import FIGURES, RESULT_FILES

PIXEL_NM = 46.82


@pytest.fixture(scope="module")
def result():
    stack, _ = simulate("small", n_positions=8, seed=6)
    return analyze(stack, pixel_size_nm=PIXEL_NM, source="sim <small>.tif", source_sha256="ab" * 32)


class _Parser(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.title, self._in_title, self.resources = [], "", False, []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        self._in_title = tag == "title"
        self.resources += [value for name, value in attrs if name in ("src", "href") and value]

    def handle_endtag(self, tag):
        self._in_title = False

    def handle_data(self, data):
        if self._in_title:
            self.title += data


def parse(text):
    parser = _Parser()
    parser.feed(text)
    parser.close()
    return parser


def test_report_holds_provenance_budget_figures_and_nothing_external(result):
    text = report_html(result)
    page = parse(text)
    assert text.startswith("<!DOCTYPE html>") and "measurement report" in page.title
    assert "ab" * 32 in text and escape(__version__) in text
    assert "sim &lt;small&gt;.tif" in text and "<small>" not in text  # every text escaped
    for budget in result.summary["uncertainty_budget"].values():
        assert f"<td>{escape(budget['measurand'])}</td>" in text
    for key in result.summary["measured_over_theory"]:
        assert f"<td>{escape(key)}</td>" in text
    for name in result.summary["parameters"]:
        assert f"<td>{escape(name)}</td>" in text
    images = [r for r in page.resources if r.startswith("data:image/png;base64,")]
    assert len(images) == len(FIGURES) == page.tags.count("img")
    assert page.resources == images  # no other src or href
    assert not re.search(r"https?://", text) and "<script" not in text and "<link" not in text


def test_report_renders_a_summary_of_nans(result):
    def nan(value):
        if isinstance(value, dict):
            return {k: nan(v) for k, v in value.items()}
        if isinstance(value, list):
            return [nan(v) for v in value]
        return math.nan if isinstance(value, float) else value

    summary = nan(result.summary)
    summary["messages"] = ["one device particle: translation only"]
    text = report_html(dataclasses.replace(result, summary=summary))
    words = re.sub(r'src="data:[^"]*"', "", text)
    assert "n/a" in words and not re.search(r"\bnan\b", words, re.IGNORECASE)
    assert "one device particle: translation only" in text
    parse(text)


def test_write_report_never_overwrites_unasked(result, tmp_path):
    path = write_report(result, tmp_path / "out")
    assert path == (tmp_path / "out" / "report.html").resolve() and path.is_file()
    before = path.read_bytes()
    with pytest.raises(InputError, match="already holds report.html"):
        write_report(result, tmp_path / "out")
    assert path.read_bytes() == before
    write_report(result, tmp_path / "out", force=True)


def test_save_with_report_is_one_set(result, tmp_path):
    out = result.save(tmp_path / "out", report=True)
    assert (out / "report.html").is_file() and all((out / name).is_file() for name in RESULT_FILES)
    (out / "notes.txt").write_text("mine")
    result.save(out, force=True)  # without the report: the earlier report goes with the earlier set
    assert not (out / "report.html").exists() and (out / "notes.txt").read_text() == "mine"
    with pytest.raises(InputError, match="already holds"):
        result.save(out)


def test_analyze_report_writes_report_html(tmp_path, capsys):
    sim = tmp_path / "sim"
    assert main(["simulate", "--preset", "small", "--positions", "8", "--seed", "6", "--out", str(sim)]) == 0
    out = tmp_path / "analysis"
    code = main(["analyze", str(sim / "stack.ome.tif"), "--out", str(out), "--report", "--no-figures"])
    assert code == 0, capsys.readouterr().err
    text = (out / "report.html").read_text(encoding="utf-8")
    page = parse(text)
    assert "stack.ome.tif" in page.title and page.tags.count("img") == len(FIGURES)
    from napari_mems_kin.io.files import file_sha256

    assert file_sha256(sim / "stack.ome.tif") in text
    assert not (out / "figures").exists()


def test_report_lists_the_decisions_sigmas_and_messages(result):
    from napari_mems_kin.results.decisions import decisions

    text = report_html(result)
    assert "What the analysis decided" in text and "mode: actuator" in text
    assert "--mode decides" in text  # the controls named as the command line names them
    assert len(decisions(result)) >= 3 and "σx per frame (rest pairs)" in text and "σy per frame" in text
    assert "<h2>Messages</h2>\n<p>None.</p>" not in text or not result.messages
