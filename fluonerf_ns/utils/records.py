"""The run records behind docs/results.md: one compact JSON file per measurement, committed beside the docs.

Every record says what was measured (``section``, ``title``), by which command, at which commit and on
which machine, and holds the figures themselves in one of these kinds:

``table``
    ``columns`` (cell titles) and ``rows`` (lists of cells, numbers or text): any figure, any new kind of row.
``bench``
    ``bench``: a ``fluonerf-bench`` run made compact (``results/bench_record.py``: ``compact_results``); the page shows its
    table per scene and ``fluonerf-results`` redraws its figures.
``pending``
    a figure with no stored record yet: the page says so and gives the command that would make it.

Optional fields: ``notes`` (one or two sentences shown under the table), ``order`` (position on the page,
smaller first; default 100). A record carries no date: its commit dates it.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Sequence

KINDS = ("table", "bench", "pending")
REQUIRED = {"kind": str, "section": str, "title": str, "command": str, "commit": str, "machine": str}
OPTIONAL = {"notes": str, "order": int, "columns": list, "rows": list, "bench": dict}


class RecordError(ValueError):
    """A record file that cannot be read: the message names the file and the field."""


@dataclass
class Record:
    """One measurement as stored in a record file."""

    path: Path
    kind: str
    section: str
    title: str
    command: str
    commit: str
    machine: str
    notes: str = ""
    order: int = 100
    columns: List[str] = field(default_factory=list)
    rows: List[List[Any]] = field(default_factory=list)
    bench: Dict[str, Any] = field(default_factory=dict)


def parse_record(data: Any, path: Path) -> Record:
    """A record from the JSON object ``data`` read from ``path``; a bad one raises RecordError."""
    if not isinstance(data, dict):
        raise RecordError(f"{path}: a record is a JSON object, not {type(data).__name__}")
    unknown = sorted(set(data) - set(REQUIRED) - set(OPTIONAL))
    if unknown:
        raise RecordError(f"{path}: unknown field {unknown[0]!r} (fields: {', '.join([*REQUIRED, *OPTIONAL])})")
    for name, kind in {**REQUIRED, **OPTIONAL}.items():
        if name not in data:
            if name in REQUIRED:
                raise RecordError(f"{path}: field {name!r} is missing")
            continue
        if not isinstance(data[name], kind) or (kind is int and isinstance(data[name], bool)):
            raise RecordError(f"{path}: field {name!r} must be {kind.__name__}, not {type(data[name]).__name__}")
    if data["kind"] not in KINDS:
        raise RecordError(f"{path}: field 'kind' is {data['kind']!r}; one of {', '.join(KINDS)}")
    record = Record(path=path, **data)
    if record.kind == "table":
        if not record.columns or not record.rows:
            raise RecordError(f"{path}: a 'table' record needs 'columns' and 'rows'")
        for index, row in enumerate(record.rows, start=1):
            if not isinstance(row, list) or len(row) != len(record.columns):
                cells = len(row) if isinstance(row, list) else type(row).__name__
                raise RecordError(f"{path}: field 'rows' row {index} has {cells} cells; 'columns' has {len(record.columns)}")
    if record.kind == "bench" and not isinstance(record.bench.get("runs"), dict):
        raise RecordError(f"{path}: a 'bench' record needs 'bench' with its 'runs' (fluonerf-bench writes it as record.json)")
    return record


def read_record(path: Path) -> Record:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as error:
        raise RecordError(f"{path}: line {error.lineno}: not JSON ({error.msg})") from None
    return parse_record(data, Path(path))


def read_records(folder: Path) -> List[Record]:
    """Every ``*.json`` record in ``folder``, in page order (``order``, then file name)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise RecordError(f"{folder}: no such folder of records")
    records = [read_record(path) for path in sorted(folder.glob("*.json"))]
    return sorted(records, key=lambda record: (record.order, record.path.name))


def table_record(section: str, title: str, command: Sequence[str], columns: List[str], rows: List[List[Any]],
                 device: str = "cpu", notes: str = "", order: int = 100) -> Dict[str, Any]:
    """A 'table' record of a command run in this process (its commit and machine filled in)."""
    import shlex

    from fluonerf_ns.utils.provenance import machine_description, source_commit

    record = {"kind": "table", "section": section, "title": title, "command": shlex.join(command), "commit": source_commit(),
              "machine": machine_description(device), "order": order, "columns": columns, "rows": rows}
    if notes:
        record["notes"] = notes
    return record


def record_json(record: Dict[str, Any]) -> str:
    """A record's file text: compact (one run's figures per line is enough) and stable for diffs."""
    return json.dumps(record, indent=1, ensure_ascii=False, sort_keys=False) + "\n"


def write_record(record: Dict[str, Any], path: Path) -> Path:
    """Check ``record`` and write it to ``path`` (written then renamed)."""
    path = Path(path)
    parse_record(record, path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(record_json(record), encoding="utf-8")
    os.replace(temporary, path)
    return path
