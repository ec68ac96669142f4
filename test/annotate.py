"""Shared by the cross-package tests: a sample bag annotated the unattended way (simulated scribbles)."""

import subprocess
from pathlib import Path

from groot_common.runtime import resolve_executable

REPO = Path(__file__).resolve().parents[1]
SAMPLE_BAGS = [REPO / "bags" / "sample" / "lift-canonical-seed7", REPO / "bags" / "sample" / "lift-canonical-seed8"]


def annotate_sample(out: Path, *, bag: Path = SAMPLE_BAGS[0], size: int = 0, env=None) -> Path:
    """``groot_annotate BAG --scribbles-from-sim-masks --names cube,robot --out OUT`` (at ``size`` × ``size`` when
    given); fails the test with the tool's message when it does not succeed."""
    command = [resolve_executable("groot_perception", "groot_annotate"), str(bag), "--scribbles-from-sim-masks",
               "--names", "cube,robot", "--out", str(out)]
    if size:
        command += ["--width", str(size), "--height", str(size)]
    made = subprocess.run(command, capture_output=True, text=True, timeout=120, env=env)
    assert made.returncode == 0, made.stderr
    return out
