#!/usr/bin/env python3
"""``groot_bag2dataset --workers``: wall time of converting a folder of episode bags in one process and in N, in
the same run, and whether the sets are the same (docs/training.md).

    .venv/bin/python bench/convert_bench.py BAGS_FOLDER [--workers 1 2] [--vos tabletop] [--name NAME]

The first bag is annotated from its simulator masks (``groot_annotate --scribbles-from-sim-masks``), then every
bag is converted once per worker count, each into its own file; every array of each set is compared with the
first one's. Results: bench/results/convert/NAME.{json,md}. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
from results_io import save_results

from groot_common.runtime import resolve_executable

NAMES = {"lift": "cube,robot", "stack": "red cube,green cube,robot", "libero_moka_pot": "moka pot,stove,robot"}


def same_arrays(a: Path, b: Path) -> bool:
    with h5py.File(a) as first, h5py.File(b) as second:
        names = []
        first.visit(names.append)
        other = []
        second.visit(other.append)
        if names != other:
            return False
        return all(np.array_equal(first[n][()], second[n][()]) for n in names if isinstance(first[n], h5py.Dataset))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("bags", type=Path, help="folder of episode bags (make collect ... OUT=...)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--vos", default="tabletop", choices=["tabletop", "oracle"])
    parser.add_argument("--task", default="stack", choices=sorted(NAMES), help="names the annotated objects")
    parser.add_argument("--name", default="convert")
    args = parser.parse_args()
    bags = sorted(p for p in args.bags.iterdir() if (p / "metadata.yaml").is_file())
    if not bags:
        raise SystemExit(f"{args.bags}: no episode bags (folders with metadata.yaml)")
    with tempfile.TemporaryDirectory(prefix="convert-bench-") as work:
        work = Path(work)
        subprocess.run([resolve_executable("groot_perception", "groot_annotate"), str(bags[0]),
                        "--scribbles-from-sim-masks", "--names", NAMES[args.task], "--out", str(work / "annotation")],
                       check=True, capture_output=True)
        rows, first = [], None
        for workers in args.workers:
            out = work / f"workers{workers}.hdf5"
            start = time.perf_counter()
            subprocess.run([resolve_executable("groot_policy", "groot_bag2dataset"), *map(str, bags), "--annotation",
                            str(work / "annotation"), "--out", str(out), "--vos", args.vos, "--workers", str(workers)],
                           check=True, capture_output=True)
            wall = time.perf_counter() - start
            with h5py.File(out) as f:
                frames = int(f["data"].attrs["total"])
            first = first or out
            rows.append({"workers": workers, "wall_s": wall, "frames": frames, "same_as_first": same_arrays(first, out)})
            print(f"workers {workers}: {wall:.1f} s", flush=True)
    base = rows[0]["wall_s"]
    table = ("| workers | bags | frames | wall s | speed-up | same arrays as the first |\n|---|---|---|---|---|---|\n"
             + "\n".join(f"| {r['workers']} | {len(bags)} | {r['frames']} | {r['wall_s']:.1f} | "
                         f"{base / r['wall_s']:.2f}× | {'yes' if r['same_as_first'] else 'NO'} |" for r in rows))
    save_results("convert", args.name, f"groot_bag2dataset on {len(bags)} bags ({args.vos} VOS)", table,
                 rows=rows, bags=len(bags), vos=args.vos)


if __name__ == "__main__":
    main()
