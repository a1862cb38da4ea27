"""Run records and docs/results.md: a record's format is checked with one message per fault, the page
is what the records give, and fluonerf-results writes nothing half-done."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fluonerf_ns.results.cli import Results
from fluonerf_ns.results.markdown import results_page
from fluonerf_ns.utils.records import RecordError, read_records, write_record

ROOT = Path(__file__).resolve().parents[1]

TABLE = {
    "kind": "table", "section": "Demo", "title": "bash scripts/demo.sh", "command": "bash scripts/demo.sh",
    "commit": "0123abc", "machine": "2 CPU cores", "columns": ["PSNR dB", "wall s"], "rows": [[34.2219, 576]],
}


def test_a_table_record_becomes_a_row_of_the_page_with_its_command_commit_and_machine(tmp_path):
    write_record(TABLE, tmp_path / "demo.json")
    write_record({**TABLE, "kind": "pending", "title": "six seeds", "columns": [], "rows": [], "order": 5}, tmp_path / "z.json")
    records = read_records(tmp_path)
    assert [r.path.name for r in records] == ["z.json", "demo.json"]  # order first, then the file name
    page = results_page(records, {})
    assert "| 34.22 | 576 |" in page
    assert "`bash scripts/demo.sh` · commit `0123abc` · 2 CPU cores" in page
    assert "**No stored record yet.**" in page
    assert page.index("### six seeds") < page.index("### bash scripts/demo.sh")


@pytest.mark.parametrize(
    "change, message",
    [
        ({"rows": [[34.2]]}, "field 'rows' row 1 has 1 cells; 'columns' has 2"),
        ({"kind": "plot"}, "field 'kind' is 'plot'; one of table, bench, pending"),
        ({"commit": 7}, "field 'commit' must be str, not int"),
        ({"date": "today"}, "unknown field 'date' (fields: kind, section, title, command, commit, machine, notes, order, columns, rows, bench)"),
        ({"order": True}, "field 'order' must be int, not bool"),
    ],
)
def test_a_bad_record_is_refused_naming_the_file_and_the_field(tmp_path, change, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({**TABLE, **change}))
    with pytest.raises(RecordError) as error:
        read_records(tmp_path)
    assert str(error.value) == f"{path}: {message}"


def test_a_missing_field_and_broken_json_are_named(tmp_path):
    record = dict(TABLE)
    del record["machine"]
    (tmp_path / "a.json").write_text(json.dumps(record))
    with pytest.raises(RecordError, match=r"a.json: field 'machine' is missing$"):
        read_records(tmp_path)
    (tmp_path / "a.json").write_text('{"kind": "table",\n "section": }')
    with pytest.raises(RecordError, match=r"a.json: line 2: not JSON"):
        read_records(tmp_path)


def test_fluonerf_results_reports_a_bad_record_in_one_line_and_leaves_the_page_alone(tmp_path):
    records, page = tmp_path / "records", tmp_path / "results.md"
    records.mkdir()
    write_record(TABLE, records / "demo.json")
    page.write_text("before\n")
    (records / "bad.json").write_text(json.dumps({**TABLE, "rows": [[1, 2, 3]]}))
    result = subprocess.run([sys.executable, "-m", "fluonerf_ns.results.cli", "--records-dir", str(records), "--output", str(page)],
                            capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 1
    assert result.stderr.strip() == f"fluonerf-results: error: {records / 'bad.json'}: field 'rows' row 1 has 3 cells; 'columns' has 2"
    assert "Traceback" not in result.stderr and page.read_text() == "before\n"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["bad.json", "demo.json", "records", "results.md"]


def test_check_fails_when_the_page_is_not_what_the_records_give(tmp_path):
    write_record(TABLE, tmp_path / "r" / "demo.json")
    config = Results(records_dir=tmp_path / "r", output=tmp_path / "results.md", figures=False)
    config.main()
    Results(records_dir=config.records_dir, output=config.output, check=True).main()
    write_record({**TABLE, "rows": [[34.0, 576]]}, tmp_path / "r" / "demo.json")
    with pytest.raises(RecordError, match="is not what .* gives; run fluonerf-results"):
        Results(records_dir=config.records_dir, output=config.output, check=True).main()


def test_the_committed_results_page_is_what_the_committed_records_give():
    Results(records_dir=ROOT / "docs" / "records", output=ROOT / "docs" / "results.md", images_dir=ROOT / "docs" / "images",
            check=True).main()


def test_the_demo_writes_its_result_as_a_record(tmp_path):
    from fluonerf_ns.scripts.demo import Demo

    demo = Demo(output_dir=tmp_path)
    summary = {"RP": {"psnr": 34.9}, "W": {"psnr": 33.1},
               "all": {"psnr": 34.2219, "psnr_linear": 39.7249, "ssim": 0.93712, "delta_e2000": 1.7314}}
    demo.write_record(summary)
    [record] = read_records(tmp_path)
    assert record.section == "Demo" and record.title == "Demo: pumpkin on the display rig at 64 px, fluonerf-cpu, 2000 iterations"
    assert record.columns[:5] == ["novel lights", "PSNR dB (8-bit sRGB)", "PSNR dB (linear)", "SSIM", "ΔE00"]
    assert record.rows[0][:5] == [2, 34.22, 39.72, 0.937, 1.73]
    assert record.command.startswith("fluonerf-demo")
