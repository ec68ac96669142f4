"""Saving a benchmark's results: ``bench/results/NAME.json`` (machine-readable) and ``NAME.md`` (the table)."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def cpu_description(cpuinfo: str = "/proc/cpuinfo") -> str:
    """The CPU the numbers came from, e.g. 'AMD EPYC (family 25 model 1), AVX2': hosts of this project's
    2-core kind have been an AVX-512 Xeon and an AVX2 EPYC, and the policy tick on the second took ~2x as long."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return platform.processor() or "unknown CPU"
    fields = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    flags = set(fields.get("flags", "").split())
    simd = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "no AVX2"
    family = ""
    if "cpu family" in fields and "model" in fields:
        family = f" (family {fields['cpu family']} model {fields['model']})"
    return f"{fields.get('model name', 'unknown CPU')}{family}, {simd}"


def save_results(name: str, title: str, table: str, **record) -> dict:
    """Print ``table`` and write both files; ``record`` holds the measured rows and the settings."""
    print("\n" + table)
    RESULTS.mkdir(exist_ok=True)
    record = {"benchmark": name, "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "host": platform.node(),
              "cpus": os.cpu_count(), "cpu": cpu_description(), "loadavg": os.getloadavg(), **record}
    (RESULTS / f"{name}.json").write_text(json.dumps(record, indent=2))
    (RESULTS / f"{name}.md").write_text(
        f"{title} ({record['time']}, {record['cpus']} CPUs: {record['cpu']}, "
        f"load average {record['loadavg'][0]:.2f}):\n\n{table}\n")
    print(f"\nsaved {RESULTS / (name + '.json')} and {RESULTS / (name + '.md')}")
    return record
