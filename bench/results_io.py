"""Saving a benchmark's results: ``bench/results/<bench>/NAME.json`` (machine-readable) and ``NAME.md`` (the table),
each with what produced it: the command, the commit, the host's CPU and load."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
REPO = RESULTS.parents[1]


def results_dir(bench: str) -> Path:
    """``bench/results/<bench>/``, made if missing: one folder per benchmark script."""
    folder = RESULTS / bench
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def code_version() -> str:
    """The checkout's commit, ``+dirty`` when tracked files differ from it."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO,
                               capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def command_line() -> str:
    """How the benchmark was run, relative to the repository (no machine paths)."""
    script = Path(sys.argv[0]).resolve()
    shown = script.relative_to(REPO) if script.is_relative_to(REPO) else script.name
    return " ".join([str(shown), *sys.argv[1:]])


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


def save_results(bench: str, name: str, title: str, table: str, **record) -> dict:
    """Print ``table`` and write both files under ``bench/results/<bench>/``; ``record`` holds the measured rows
    and the settings."""
    print("\n" + table)
    folder = results_dir(bench)
    record = {"benchmark": name, "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": command_line(),
              "commit": code_version(), "host": platform.node(), "cpus": os.cpu_count(), "cpu": cpu_description(),
              "loadavg": os.getloadavg(), **record}
    (folder / f"{name}.json").write_text(json.dumps(record, indent=2))
    (folder / f"{name}.md").write_text(
        f"{title} ({record['time']}, commit {record['commit']}, {record['cpus']} CPUs: {record['cpu']}, "
        f"load average {record['loadavg'][0]:.2f}).\n\n`{record['command']}`\n\n{table}\n")
    print(f"\nsaved {(folder / name).relative_to(REPO)}.json and .md")
    return record
