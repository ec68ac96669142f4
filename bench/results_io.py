"""Saving a benchmark's results: ``bench/results/NAME.json`` (machine-readable) and ``NAME.md`` (the table)."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def save_results(name: str, title: str, table: str, **record) -> dict:
    """Print ``table`` and write both files; ``record`` holds the measured rows and the settings."""
    print("\n" + table)
    RESULTS.mkdir(exist_ok=True)
    record = {"benchmark": name, "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "host": platform.node(),
              "cpus": os.cpu_count(), "loadavg": os.getloadavg(), **record}
    (RESULTS / f"{name}.json").write_text(json.dumps(record, indent=2))
    (RESULTS / f"{name}.md").write_text(
        f"{title} ({record['time']}, {record['cpus']} CPUs, load average {record['loadavg'][0]:.2f}):\n\n{table}\n")
    print(f"\nsaved {RESULTS / (name + '.json')} and {RESULTS / (name + '.md')}")
    return record
