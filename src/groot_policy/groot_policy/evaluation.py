"""``groot_eval``: closed-loop success of a policy through the whole graph, per setting and seed (no rclpy here).

    groot_eval --task stack --checkpoint checkpoints/stack/policy.pt --annotation checkpoints/stack/annotation \\
        --settings canonical background-hard camera-hard new-object --seeds 0 1 2 --episodes 20 --out results/eval/stack
    groot_eval ... --seeds 0 1 2 --checkpoint runs/seed0/policy.pt runs/seed1/policy.pt runs/seed2/policy.pt
                                                                  # the paper's protocol: a trained model per seed
    groot_eval ... --vos oracle                                   # the perception upper bound
    groot_eval ... --setting-param camera-hard:camera_yaw_deg=30  # a magnitude of one setting
    groot_eval ... --sim horizon=200                              # any sim_bridge parameter, every setting
    groot_eval ... --settings new-object --new-object-correspondence   # also: new-object primed by correspondence
    groot_eval ... --robot-model                                  # the arm's pixels from its joints: <method>+robot-model
    groot_eval ... --clock realtime                               # the robot does not wait: rows <method>+realtime
    groot_eval ... --clock realtime --fault dropped-frames        # a deployment fault: rows <method>+realtime+NAME

Each (setting, seed) cell runs ``config/graphs/closed_loop.yaml`` (sim bridge → rgbd → vos → pointcloud → policy,
lockstep) as real processes for ``--episodes`` episodes, and is saved as ``cells/<method>/<setting>/seed<k>.json`` with the
episodes, the wall and CPU seconds it took and everything that defines it. A cell already saved with the same
definition is skipped, so an interrupted or partial protocol resumes and the table can be built in parts.
``episodes.csv``, ``summary.json``, ``table.md`` (success mean ± std over seeds, the paper's Table 1 layout) and
``success.png`` are rewritten from every saved cell after each one.

``--clock realtime`` runs the graph as a robot runs it (docs/simulation.md): the stand-in steps physics at 20 Hz
of wall time with the newest command and its camera exposes on its own clock, and ``policy_node`` acts on its timer
(both ``clock_mode: realtime``). Its cells are method ``<method>+realtime``, beside the lockstep rows of the same
table; realtime results depend on the machine's load, so run nothing else beside them. ``--fault NAME`` adds one
of the deployment faults of :data:`groot_common.tasks.FAULTS` (depth noise and holes, dropped, late and delayed
frames, a camera bumped after calibration) to every cell, as rows ``<method>[+realtime]+NAME``.

``--new-object-correspondence`` adds, for each new-object seed, a cell of method ``<method>+correspondence``:
``vos_node`` primes every episode on its first frame through the correspondence model
(:mod:`groot_perception.correspondence`) instead of on the training annotation, so both rows stand side by side
in the table. Its VOS is recorded as ``tabletop+correspondence``.

Seed ``k`` runs episodes with simulator seeds ``EVAL_SEED_BASE + 1000 k + i`` (the demonstrations use 0..N-1)
and the policy with seed ``k``.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import os
import queue
import re
import resource
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np
from tqdm import tqdm

from groot_common.tasks import (EVAL_SEED_BASE, FAULTS, REALTIME_FAULTS, SETTING_NAMES as SETTINGS, TASKS,
                                task_settings)
from groot_common.config_files import installed_config_dir
from groot_common.files import atomic_path
from groot_policy.checkpoint import file_sha256 as sha256, load_checkpoint
from groot_policy.media import episode_media
from groot_common.runtime import PARENT_PID_VAR, resolve_executable, ros_child_environment

LOG = logging.getLogger("groot.eval")

CORRESPONDENCE = "correspondence"
REALTIME = "realtime"
CLOCKS = ("lockstep", REALTIME)
STALL_S = 120.0   # a cell whose graph prints nothing for this long is stopped and reported
ENDED = re.compile(r"episode (\d+) ended: success=(True|False) after (\d+) steps"
                   r"(?:; the applied commands answered frames (\d+) ms old at the median.*?; one new command in "
                   r"(\d+) % of steps)?")
STARTED = re.compile(r"episode (\d+) started: (\S+)")


def repository_root() -> Path:
    """The checkout holding ``config/graphs`` (the working directory, else above this installed module), else the
    install's share/groot_common (its config/, through the ament index): groot_eval runs outside a checkout too."""
    for candidate in (Path.cwd(), *Path(__file__).resolve().parents):
        if (candidate / "config/graphs/closed_loop.yaml").is_file():
            return candidate
    installed = installed_config_dir().parent
    if (installed / "config/graphs/closed_loop.yaml").is_file():
        return installed
    raise ValueError(f"config/graphs/closed_loop.yaml not found: not in a groot-ros checkout, nor in {installed}")


def repo_relative(path: Path, root: Path) -> str:
    """``path`` relative to the checkout when it lies inside it (saved results carry no machine paths), else
    absolute."""
    path = Path(path).resolve()
    return str(path.relative_to(root)) if path.is_relative_to(root) else str(path)


def code_version(root: Path) -> str:
    """The checkout's commit, with ``+dirty`` when tracked code or configuration (``src/``, ``config/``) differs
    from it ("unknown" outside git) — not results, which the evaluation itself rewrites. Saved with each cell,
    outside its definition: a code change does not invalidate saved cells, but shows."""
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10)
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--",
                                 "src", "config"],
                                capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    if commit.returncode != 0:
        return "unknown"
    return commit.stdout.strip() + ("+dirty" if status.stdout.strip() else "")


@dataclass
class CellSpec:
    """Everything that defines one (setting, seed) cell; a saved cell is reused only when this is unchanged."""
    method: str                  # paths below: relative to the checkout when inside it (repo_relative)
    task: str
    setting: str
    seed: int
    episodes: int
    checkpoint: str
    checkpoint_sha256: str
    annotation: str
    vos: str
    sim_parameters: Dict[str, str] = field(default_factory=dict)
    policy_parameters: Dict[str, str] = field(default_factory=dict)
    vos_parameters: Dict[str, str] = field(default_factory=dict)
    graph: str = "config/graphs/closed_loop.yaml"
    media_dir: str = ""     # with the recorded graph: where the episode bags go

    def as_dict(self) -> Dict:
        """The spec as its cell file records it; ``vos_parameters`` only when set, so the cells written before
        it existed still match their spec (and are not run again)."""
        spec = asdict(self)
        if not spec["vos_parameters"]:
            del spec["vos_parameters"]
        return spec

    def launch_command(self, launcher: str, root: Path) -> List[str]:
        params = {"sim_bridge.task": self.task, "sim_bridge.setting": self.setting,
                  "sim_bridge.episodes": str(self.episodes),
                  "sim_bridge.seed": str(EVAL_SEED_BASE + 1000 * self.seed),
                  "policy_node.checkpoint": str(root / self.checkpoint), "policy_node.seed": str(self.seed)}
        if self.vos:   # the point-cloud graph (the RGB-D baseline's graph has no VOS)
            backend, _, priming = self.vos.partition("+")
            params.update({"vos_node.backend": backend, "vos_node.annotation": str(root / self.annotation),
                           "pointcloud_node.object_ids": json.dumps(TASKS[self.task].object_ids)})
            if priming == CORRESPONDENCE:
                params["vos_node.correspond_on_episode"] = "true"
        if not self.vos.startswith("oracle"):   # nothing reads /sim/*: the stand-in skips rendering the masks
            params["sim_bridge.publish_sim_truth"] = "false"
        params.update({f"sim_bridge.{k}": v for k, v in self.sim_parameters.items()})
        params.update({f"policy_node.{k}": v for k, v in self.policy_parameters.items()})
        params.update({f"vos_node.{k}": v for k, v in self.vos_parameters.items()})
        if self.media_dir:
            params["recorder.output_dir"] = str(root / self.media_dir)
        command = [launcher, str(root / self.graph)]
        for key, value in params.items():
            command += ["-p", f"{key}={value}"]
        return command


def checkpoint_observation(path: Path, task: str) -> str:
    """What a checkpoint's network observes ('points' or 'rgbd'); refuses a checkpoint that cannot run ``task``
    (corrupt, or trained for another number of objects) before any graph starts."""
    net, _, _ = load_checkpoint(path)   # integrity, format, configuration: refused by name
    config = net.config
    if config.observation == "points" and config.num_objects != len(TASKS[task].objects):
        raise ValueError(f"checkpoint {path}: trained for {config.num_objects} object(s), task {task!r} has "
                         f"{len(TASKS[task].objects)} ({', '.join(TASKS[task].object_names)}): a checkpoint of "
                         "another task?")
    return config.observation


def cell_path(out: Path, method: str, setting: str, seed: int) -> Path:
    return out / "cells" / method / setting / f"seed{seed}.json"


def failure_path(cell: Path) -> Path:
    """Where a cell that failed to run (a graph that hung, crashed or stalled) is recorded: beside the cell, never
    counted as results and never reused by a resume."""
    return cell.with_name(cell.stem + ".failed.json")


def stop_graph(process: subprocess.Popen) -> None:
    """SIGINT to the launcher (it stops its nodes), then kill after 20 s."""
    if process.poll() is not None:
        return
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=20)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def run_cell(spec: CellSpec, out: Path, env: Dict[str, str], launcher: str, root: Path,
             timeout_s: float, stop: Optional[threading.Event] = None) -> Dict:
    """Run one cell's graph (or return the saved one with the same definition); ``stop`` set: the graph is
    stopped and the cell fails (another thread's Ctrl-C or SIGTERM)."""
    path = cell_path(out, spec.method, spec.setting, spec.seed)
    if path.is_file():
        saved = json.loads(path.read_text())
        if saved.get("spec") == spec.as_dict() and len(saved.get("episodes", [])) == spec.episodes:
            return saved
        LOG.info("%s: saved with another definition; running again", path)
    with cell_lock(path):
        return _run_unlocked(spec, path, out, env, launcher, root, timeout_s, stop)


class CellBusy(RuntimeError):
    """Another groot_eval process is running this cell: not a failure of the cell."""


@contextmanager
def cell_lock(path: Path):
    """One process per cell: a second groot_eval on the same --out would overwrite the cell's log, from which the
    first one reads its episodes. A lock whose process is gone (killed) is taken over."""
    lock = path.with_suffix(".lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    # The lock appears with its owner's pid already in it (written aside, then hard-linked, which fails when the
    # lock exists), so no other process can read it empty and take it for a dead one's.
    claim = lock.with_name(f".{lock.name}.{os.getpid()}")
    claim.write_text(str(os.getpid()))
    try:
        for _ in range(2):
            try:
                os.link(claim, lock)
                break
            except FileExistsError:
                owner = lock.read_text().strip()
                if owner.isdigit() and _alive(int(owner)):
                    raise CellBusy(f"{path.parent.name} seed {path.stem[4:]}: being run by groot_eval process "
                                       f"{owner} ({lock}); use another --out for a concurrent run") from None
                lock.unlink(missing_ok=True)
        else:
            raise RuntimeError(f"{lock}: could not be taken")
    finally:
        claim.unlink(missing_ok=True)
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _run_unlocked(spec: CellSpec, path: Path, out: Path, env: Dict[str, str], launcher: str, root: Path,
                  timeout_s: float, stop: Optional[threading.Event] = None) -> Dict:
    command = spec.launch_command(launcher, root)
    log_path = out / "logs" / spec.method / spec.setting / f"seed{spec.seed}.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.monotonic()
    returncode, why = None, "timed out"
    with open(log_path, "w") as log:
        process = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT)
        last_size, last_growth = 0, time.monotonic()
        try:
            while True:
                try:
                    returncode = process.wait(timeout=1.0)
                    break
                except subprocess.TimeoutExpired:
                    pass
                if stop is not None and stop.is_set():
                    stop_graph(process)
                    returncode, why = None, "stopped with groot_eval"
                    break
                size = log_path.stat().st_size
                if size != last_size:
                    last_size, last_growth = size, time.monotonic()
                # A lockstep graph that logs nothing for this long has stalled (every episode logs its end).
                if time.monotonic() - last_growth > STALL_S or time.monotonic() - start > timeout_s:
                    why = "stalled (no output for %.0f s)" % STALL_S if time.monotonic() - last_growth > STALL_S else why
                    stop_graph(process)
                    returncode = None
                    break
        except BaseException:   # Ctrl-C or SIGTERM of groot_eval: the graph must not outlive it
            stop_graph(process)
            raise
    wall = time.monotonic() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    output = log_path.read_text(errors="replace")
    names = dict(STARTED.findall(output))
    episodes = [{"episode": int(i), "episode_id": names.get(i, ""), "success": s == "True", "steps": int(n),
                 # realtime: how old the applied commands' frames were, and the share of steps that got one new command
                 **({"command_age_ms": int(age), "steps_one_command_pct": int(one)} if age else {})}
                for i, s, n, age, one in ENDED.findall(output)]
    if returncode != 0 or len(episodes) != spec.episodes:
        raise RuntimeError(f"{spec.setting} seed {spec.seed}: the graph "
                           f"{why if returncode is None else f'exited {returncode}'} after "
                           f"{len(episodes)}/{spec.episodes} episodes; see {log_path}")
    if spec.media_dir:
        episodes = attach_media(root / spec.media_dir, episodes, root)
    cell = {"spec": spec.as_dict(), "episodes": episodes, "successes": sum(e["success"] for e in episodes),
            "wall_s": round(wall, 1), "cpu_s": round((after.ru_utime - before.ru_utime) +
                                                    (after.ru_stime - before.ru_stime), 1),
            "cpus": os.cpu_count(), "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "command": [c.replace(f"{root}/", "") for c in command],
            "code": code_version(root)}
    with atomic_path(path) as temporary:
        temporary.write_text(json.dumps(cell, indent=2))
    return cell


def record_failure(spec: CellSpec, out: Path, error: str, root: Path) -> None:
    """A cell whose graph hung, crashed or stalled: recorded as failed to run, with why, never as 0/N."""
    path = failure_path(cell_path(out, spec.method, spec.setting, spec.seed))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"spec": spec.as_dict(), "error": error.replace(f"{root}/", ""),
                                "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "code": code_version(root)},
                               indent=2))


def attach_media(bag_dir: Path, episodes: List[Dict], root: Path) -> List[Dict]:
    """Render each recorded episode bag to an MP4 + PNG strip beside it; the paths (repo_relative) go into the
    episode rows."""
    bags = {p.name: p for p in bag_dir.iterdir() if (p / "metadata.yaml").is_file()} if bag_dir.is_dir() else {}
    for episode in episodes:
        bag = bags.get(episode["episode_id"])
        if bag is None:
            continue
        try:
            video, strip, _ = episode_media(bag, bag_dir.parent / "media" / episode["episode_id"])
        except ValueError as error:
            LOG.warning("%s", error)
            continue
        episode.update(video=repo_relative(video, root), overlay=repo_relative(strip, root))
    return episodes


# --- aggregation ---------------------------------------------------------------------------------------------

def load_cells(out: Path) -> List[Dict]:
    return [json.loads(p.read_text()) for p in sorted((out / "cells").glob("*/*/seed*.json"))
            if not p.name.endswith(".failed.json")]


def load_failures(out: Path) -> List[Dict]:
    """The cells that failed to run and have no result since."""
    return [json.loads(p.read_text()) for p in sorted((out / "cells").glob("*/*/seed*.failed.json"))
            if not p.with_name(p.name.replace(".failed", "")).is_file()]


def summarize(cells: Sequence[Dict]) -> List[Dict]:
    """One row per (method, setting): success rate per seed, mean ± std over seeds (population std)."""
    groups: Dict[tuple, List[Dict]] = {}
    for cell in cells:
        spec = cell["spec"]
        groups.setdefault((spec["method"], spec["setting"]), []).append(cell)
    rows = []
    order = {s: i for i, s in enumerate(SETTINGS)}
    for (method, setting), group in sorted(groups.items(), key=lambda kv: (kv[0][0], order.get(kv[0][1], 99))):
        rates = [c["successes"] / len(c["episodes"]) for c in sorted(group, key=lambda c: c["spec"]["seed"])]
        rows.append({"method": method, "setting": setting, "seeds": [c["spec"]["seed"] for c in group],
                     "episodes_per_seed": [len(c["episodes"]) for c in group], "rates": rates,
                     "mean": float(np.mean(rates)), "std": float(np.std(rates)),
                     "wall_s": float(sum(c["wall_s"] for c in group)), "cpu_s": float(sum(c["cpu_s"] for c in group)),
                     "vos": group[0]["spec"]["vos"], "checkpoint": group[0]["spec"]["checkpoint"],
                     "models": len({c["spec"].get("checkpoint_sha256", c["spec"]["checkpoint"]) for c in group})})
    return rows


def seeds_text(row: Dict) -> str:
    """How a row's seeds were run: '3 trained models × 20' (a model per seed, the paper's protocol), '1 model,
    3 seeds × 20' (evaluation seeds of one model) or '1 seed × 20'."""
    seeds, episodes = len(row["rates"]), row["episodes_per_seed"][0]
    if seeds == 1:
        return f"1 seed × {episodes}"
    if row.get("models", 1) == seeds:
        return f"{seeds} trained models × {episodes}"
    return f"{row.get('models', 1)} model{'s' if row.get('models', 1) > 1 else ''}, {seeds} seeds × {episodes}"


def markdown_table(rows: Sequence[Dict], failures: Sequence[Dict] = ()) -> str:
    failed = {}
    for f in failures:
        failed.setdefault((f["spec"]["method"], f["spec"]["setting"]), []).append(f["spec"]["seed"])
    present = {r["setting"] for r in rows} | {setting for _, setting in failed}
    settings = [s for s in SETTINGS if s in present]
    settings += sorted(present - set(settings))
    methods = sorted({r["method"] for r in rows} | {method for method, _ in failed})
    lookup = {(r["method"], r["setting"]): r for r in rows}
    lines = ["| method | " + " | ".join(settings) + " |", "|---|" + "---|" * len(settings)]
    for method in methods:
        cells = []
        for s in settings:
            r = lookup.get((method, s))
            text = "—" if r is None else f"{100 * r['mean']:.1f} ± {100 * r['std']:.1f} ({seeds_text(r)})"
            if (method, s) in failed:
                seeds = ", ".join(str(k) for k in sorted(failed[(method, s)]))
                text = f"failed to run (seed {seeds})" if r is None else f"{text}; failed to run: seed {seeds}"
            cells.append(text)
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    compute = sum(r["wall_s"] for r in rows)
    lines.append("")
    lines.append(f"Success rate in % (mean ± std over seeds; seeds × episodes per seed; trained models: one per "
                 f"seed, the paper's protocol, else evaluation seeds of one model). Compute: "
                 f"{compute / 60:.1f} min wall, {sum(r['cpu_s'] for r in rows) / 60:.1f} min CPU, "
                 f"{os.cpu_count()} CPUs.")
    return "\n".join(lines)


def plot(rows: Sequence[Dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    settings = [s for s in SETTINGS if any(r["setting"] == s for r in rows)]
    methods = sorted({r["method"] for r in rows})
    lookup = {(r["method"], r["setting"]): r for r in rows}
    figure, axis = plt.subplots(figsize=(1.6 + 1.4 * len(settings), 3.6))
    width = 0.8 / max(len(methods), 1)
    for m, method in enumerate(methods):
        measured = [(i, lookup[(method, s)]) for i, s in enumerate(settings) if (method, s) in lookup]
        x = np.array([i for i, _ in measured]) + (m - (len(methods) - 1) / 2) * width   # unmeasured: no bar
        bars = axis.bar(x, [100 * r["mean"] for _, r in measured], width, yerr=[100 * r["std"] for _, r in measured],
                        capsize=3, label=method)
        axis.bar_label(bars, fmt="%.0f", padding=2, fontsize=7)   # a 0 % bar is a label, not nothing
    axis.set_xticks(np.arange(len(settings)), settings, rotation=20)
    axis.set_ylabel("success %")
    axis.set_ylim(0, 110)
    axis.legend(loc="lower left", bbox_to_anchor=(0, 1.0), ncol=min(len(methods), 3), fontsize=8, frameon=False)
    figure.tight_layout()
    figure.savefig(path, dpi=100, format="png")
    plt.close(figure)


def write_reports(out: Path) -> List[Dict]:
    cells = load_cells(out)
    rows = summarize(cells)
    with atomic_path(out / "episodes.csv") as temporary, open(temporary, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["method", "task", "setting", "seed", "episode", "episode_id", "success", "steps", "vos",
                         "checkpoint"])
        for cell in cells:
            s = cell["spec"]
            for e in cell["episodes"]:
                writer.writerow([s["method"], s["task"], s["setting"], s["seed"], e["episode"], e["episode_id"],
                                 int(e["success"]), e["steps"], s["vos"], s["checkpoint"]])
    failures = load_failures(out)
    # Atomic, as several groot_eval processes may fan one protocol out into this folder.
    with atomic_path(out / "summary.json") as temporary:
        temporary.write_text(json.dumps({"rows": rows, "cells": len(cells), "failed_to_run": [
            {**f["spec"], "error": f["error"]} for f in failures]}, indent=2))
    with atomic_path(out / "table.md") as temporary:
        temporary.write_text(markdown_table(rows, failures) + "\n")
    if rows:
        with atomic_path(out / "success.png") as temporary:
            plot(rows, temporary)
    return rows


# --- command line --------------------------------------------------------------------------------------------

def parse_assignments(values: Sequence[str], what: str) -> Dict[str, str]:
    parsed = {}
    for value in values:
        key, sep, assigned = value.partition("=")
        if not sep or not key:
            raise ValueError(f"{what} {value!r}: expected KEY=VALUE")
        parsed[key] = assigned
    return parsed


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="groot_eval", description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--task", default="stack", choices=sorted(TASKS))
    parser.add_argument("--checkpoint", type=Path, nargs="+", required=True,
                        help="the policy; or one per --seeds entry, in order (the paper's protocol: models trained "
                             "with different seeds, make reproduce SEEDS=...), so the ± is over trained models")
    parser.add_argument("--annotation", type=Path, help="groot_annotate folder the VOS primes on (not needed for "
                        "an RGB-D baseline checkpoint)")
    parser.add_argument("--method", help="name of the method in the tables (default: groot, or groot+oracle-vos "
                        "with --vos oracle, so the two never overwrite each other's cells)")
    parser.add_argument("--settings", nargs="+", default=["canonical"], choices=SETTINGS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--vos", default="tabletop", choices=["tabletop", "oracle"])
    parser.add_argument("--robot-model", action="store_true",
                        help="the tracker is told the arm's pixels from its joint states (vos_node robot_model "
                             "panda; method <method>+robot-model)")
    parser.add_argument("--clock", default="lockstep", choices=CLOCKS,
                        help="lockstep: the simulator waits for each command (deterministic); realtime: it does not "
                             "(method <method>+realtime)")
    parser.add_argument("--fault", choices=sorted(FAULTS),
                        help="a deployment fault in every cell (method <method>[+realtime]+FAULT); "
                             f"{', '.join(REALTIME_FAULTS)} need --clock realtime")
    parser.add_argument("--new-object-correspondence", action="store_true",
                        help="also run each new-object seed primed by the correspondence model (method "
                             "<method>+correspondence), beside the annotated one")
    parser.add_argument("--sim", action="append", default=[], metavar="KEY=VALUE",
                        help="a sim_bridge parameter for every setting (e.g. horizon=200)")
    parser.add_argument("--setting-param", action="append", default=[], metavar="SETTING:KEY=VALUE",
                        help="a magnitude of one setting, e.g. camera-hard:camera_yaw_deg=30 or "
                             "new-object:object_scale=1.2 or background-hard:distractors=3")
    parser.add_argument("--policy", action="append", default=[], metavar="KEY=VALUE",
                        help="a policy_node parameter (e.g. sampling=sample)")
    parser.add_argument("--out", type=Path, required=True, help="results folder (resumable)")
    parser.add_argument("--media", action="store_true",
                        help="record what the policy saw and write an MP4 + overlay PNG per episode")
    parser.add_argument("--domain-id", type=int, default=150, help="ROS domain of the evaluation graphs (with "
                        "--jobs N: this one and the N - 1 after it)")
    parser.add_argument("--jobs", type=int, default=1, help="cells run at once on this machine, each graph in a "
                        "ROS domain of its own (lockstep cells give the same episodes whatever the number)")
    parser.add_argument("--cell-timeout", type=float, default=3600.0, help="seconds one cell may take")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s")
    if args.method is None:
        args.method = "groot" if args.vos == "tabletop" else f"groot+{args.vos}-vos"
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))   # as SystemExit, so a running graph is stopped
    try:
        root = repository_root()
        missing = [s for s in args.settings if s not in task_settings(args.task)]
        if missing:
            raise ValueError(f"--settings {' '.join(missing)}: the {args.task} stand-in has no such setting "
                             f"(expected {', '.join(task_settings(args.task))})")
        if args.episodes < 1:
            raise ValueError(f"--episodes {args.episodes}: expected ≥ 1")
        if not 1 <= args.jobs <= 32 or args.domain_id + args.jobs - 1 > 232:
            raise ValueError(f"--jobs {args.jobs} from --domain-id {args.domain_id}: expected 1..32 jobs in ROS "
                             f"domains 0..232")
        if args.jobs > 1 and args.clock == REALTIME:
            raise ValueError(f"--jobs {args.jobs} with --clock realtime: a realtime cell measures the machine it "
                             f"runs on, so it runs alone (expected --jobs 1)")
        if len(args.checkpoint) not in (1, len(args.seeds)):
            raise ValueError(f"--checkpoint: {len(args.checkpoint)} given, expected 1 or one per --seeds entry "
                             f"({len(args.seeds)})")
        for path in args.checkpoint:
            if not path.is_file():
                raise ValueError(f"checkpoint {path}: not found")
        observations = {checkpoint_observation(path, args.task) for path in args.checkpoint}
        if len(observations) > 1:
            raise ValueError(f"--checkpoint: policies of different inputs ({', '.join(sorted(observations))}); "
                             f"expected the same model trained with different seeds")
        images = observations == {"rgbd"}
        if not images and (args.annotation is None or not (args.annotation / "annotation.yaml").is_file()):
            raise ValueError(f"annotation {args.annotation}/annotation.yaml: not found (--annotation is needed for "
                             f"a point-cloud policy)")
        sim = parse_assignments(args.sim, "--sim")
        per_setting: Dict[str, Dict[str, str]] = {}
        for item in args.setting_param:
            setting, sep, assignment = item.partition(":")
            if not sep or setting not in SETTINGS:
                raise ValueError(f"--setting-param {item!r}: expected SETTING:KEY=VALUE with SETTING one of "
                                 f"{', '.join(SETTINGS)}")
            per_setting.setdefault(setting, {}).update(parse_assignments([assignment], "--setting-param"))
        policy = parse_assignments(args.policy, "--policy")
        if args.clock == REALTIME:
            for given, what in ((sim, "--sim"), (policy, "--policy")):
                if given.get("clock_mode", REALTIME) != REALTIME:
                    raise ValueError(f"{what} clock_mode={given['clock_mode']}: contradicts --clock realtime")
            sim, policy = {**sim, "clock_mode": REALTIME}, {**policy, "clock_mode": REALTIME}
        if args.fault in REALTIME_FAULTS and args.clock != REALTIME:
            raise ValueError(f"--fault {args.fault}: a fault of when frames arrive; expected --clock realtime")
        if args.fault:
            clash = sorted(set(FAULTS[args.fault]) & set(sim))
            if clash:
                raise ValueError(f"--sim {', '.join(clash)}: set by --fault {args.fault} already")
            sim = {**sim, **FAULTS[args.fault]}
        if args.robot_model and args.vos != "tabletop":
            raise ValueError(f"--robot-model: tells the tabletop tracker the arm's pixels; expected --vos tabletop "
                             f"(not {args.vos})")
        if args.new_object_correspondence and ("new-object" not in args.settings or args.vos != "tabletop"):
            raise ValueError("--new-object-correspondence: expected new-object among --settings and --vos tabletop")
        checkpoints = dict(zip(args.seeds, args.checkpoint * len(args.seeds) if len(args.checkpoint) == 1
                               else args.checkpoint))
        checkpoint_sha = {seed: sha256(path)[:16] for seed, path in checkpoints.items()}
    except ValueError as error:
        print(f"groot_eval: {error}", file=sys.stderr)
        return 2
    launcher = resolve_executable("groot_common", "groot_launch")
    args.out.mkdir(parents=True, exist_ok=True)
    cells = [(setting, seed, False) for setting in args.settings for seed in args.seeds]
    if args.new_object_correspondence and not images:
        cells += [("new-object", seed, True) for seed in args.seeds]
    def cell_spec(setting: str, seed: int, corresponded: bool) -> CellSpec:
        method = f"{args.method}+{CORRESPONDENCE}" if corresponded else args.method
        if args.robot_model:
            method += "+robot-model"
        if args.clock == REALTIME:
            method += f"+{REALTIME}"
        if args.fault:
            method += f"+{args.fault}"
        vos = f"{args.vos}+{CORRESPONDENCE}" if corresponded else args.vos
        spec = CellSpec(method, args.task, setting, seed, args.episodes, repo_relative(checkpoints[seed], root),
                        checkpoint_sha[seed], "" if images else repo_relative(args.annotation, root), "" if images else vos,
                        {**sim, **per_setting.get(setting, {})}, policy,
                        {"robot_model": "panda"} if args.robot_model and not images else {})
        if images:
            spec.graph = "config/graphs/closed_loop_rgbd.yaml"
        elif args.media:
            spec.graph = "config/graphs/closed_loop_recorded.yaml"
            spec.media_dir = repo_relative(args.out / "recorded" / method / setting / f"seed{seed}" / "bags", root)
        return spec

    # --jobs N: N cells at once, each graph in a ROS domain of its own (domain-id + slot), so they never meet.
    free_slots = queue.Queue()
    for slot in range(args.jobs):
        free_slots.put(slot)
    reports = threading.Lock()

    def run_one(spec: CellSpec) -> Optional[Dict]:
        slot = free_slots.get()
        try:
            env = ros_child_environment(domain_id=args.domain_id + slot, **{PARENT_PID_VAR: str(os.getpid())})
            cell = run_cell(spec, args.out, env, launcher, root, args.cell_timeout, stop)
        except RuntimeError as error:
            if stop.is_set():
                return None
            tqdm.write(f"[ERROR] {error}", file=sys.stderr)   # on its own line, not behind the progress bar
            if not isinstance(error, CellBusy):
                with reports:
                    record_failure(spec, args.out, str(error), root)
                    write_reports(args.out)
            return None
        finally:
            free_slots.put(slot)
        failure_path(cell_path(args.out, spec.method, spec.setting, spec.seed)).unlink(missing_ok=True)
        tqdm.write(f"{spec.method} {spec.setting} seed {spec.seed}: {cell['successes']}/{len(cell['episodes'])} "
                   f"({cell['wall_s']:.0f} s)")
        for e in cell["episodes"]:
            if "video" in e:
                tqdm.write(f"  {e['episode_id']}: {'success' if e['success'] else 'failure'} after {e['steps']} "
                           f"steps; video {e['video']}, overlay {e['overlay']}")
        with reports:
            write_reports(args.out)
        return cell

    specs = [cell_spec(*c) for c in cells]
    stop = threading.Event()
    failures = 0
    progress = tqdm(total=len(specs), desc="cells", unit="cell")
    if args.jobs == 1:
        for spec in specs:
            progress.set_postfix_str(f"{spec.method} {spec.setting} seed {spec.seed}")
            failures += run_one(spec) is None
            progress.update()
    else:
        pool = ThreadPoolExecutor(max_workers=args.jobs)
        try:
            jobs = {pool.submit(run_one, spec): spec for spec in specs}
            for job in as_completed(jobs):
                spec = jobs[job]
                failures += job.result() is None
                progress.set_postfix_str(f"{spec.method} {spec.setting} seed {spec.seed}")
                progress.update()
        except BaseException:   # Ctrl-C or SIGTERM: no graph may outlive groot_eval
            stop.set()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    progress.close()
    rows = write_reports(args.out) if load_cells(args.out) or load_failures(args.out) else []
    print(markdown_table(rows, load_failures(args.out)))
    if failures:
        print(f"groot_eval: {failures} cell(s) failed to run (recorded as such, run again on resume)",
              file=sys.stderr)
    print(f"results: {args.out}/table.md, summary.json, episodes.csv, success.png")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
