"""The closed loop through real processes (sim bridge → rgbd → vos → pointcloud → policy_node) via groot_eval:
a CI-sized run (one short lift episode, a tiny untrained checkpoint), resuming, and the report tables."""

import json
import re

import pytest
import torch

from groot_common.testing import DOMAINS_PER_WORKER, FIRST_DOMAIN
from groot_perception.pointcloud import load_workspace
from groot_policy.checkpoint import save_checkpoint
from groot_policy.evaluation import main as groot_eval, markdown_table, summarize
from groot_policy.factory import build_network, config_named
from groot_policy.model import GrootPolicyNet

from annotate import annotate_sample

HORIZON = 6


def two_domains(domain_id: int) -> int:
    """The first of two consecutive ROS domains inside this test's worker's range (``--jobs 2`` uses both)."""
    return domain_id - 1 if (domain_id - FIRST_DOMAIN) % DOMAINS_PER_WORKER == DOMAINS_PER_WORKER - 1 else domain_id


@pytest.fixture
def tiny_lift_checkpoint(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "tiny.pt"
    net = GrootPolicyNet(config_named("cpu-ee", num_objects=1, gmm_hidden=(64, 64)))
    save_checkpoint(path, net, load_workspace(), {"epoch": 0})
    return path


def test_one_short_episode_runs_end_to_end_and_resumes(tmp_path, tiny_lift_checkpoint, ros_env, monkeypatch,
                                                       domain_id):
    annotation = annotate_sample(tmp_path / "annotation", size=224, env=ros_env)
    out = tmp_path / "eval"
    argv = ["--task", "lift", "--checkpoint", str(tiny_lift_checkpoint), "--annotation", str(annotation),
            "--episodes", "1", "--settings", "camera-hard", "--sim", f"horizon={HORIZON}", "--out", str(out),
            "--domain-id", str(domain_id), "--cell-timeout", "240"]
    assert groot_eval(argv) == 0
    cell_file = out / "cells" / "groot" / "camera-hard" / "seed0.json"
    cell = json.loads(cell_file.read_text())
    # The bridge steps in lockstep only on a twist stamped with its observation: HORIZON steps = HORIZON answers.
    assert cell["episodes"] == [{"episode": 0, "episode_id": "lift-camera-hard-seed100000", "success": False,
                                 "steps": HORIZON}]
    log = (out / "logs" / "groot" / "camera-hard" / "seed0.log").read_text()
    assert "rejected" not in log and "no mask for this frame" not in log and "dropped" not in log, log[-3000:]
    assert cell["wall_s"] > 0 and cell["spec"]["vos"] == "tabletop"
    assert re.fullmatch(r"[0-9a-f]{40}(\+dirty)?|unknown", cell["code"]) and "code" not in cell["spec"]
    for name in ("table.md", "summary.json", "episodes.csv", "success.png"):
        assert (out / name).is_file(), name
    assert "camera-hard" in (out / "table.md").read_text()
    # A second run finds the cell saved with the same definition and does not run the graph again.
    before = cell_file.stat().st_mtime_ns
    assert groot_eval(argv) == 0
    assert cell_file.stat().st_mtime_ns == before


def test_cells_run_at_once_give_the_episodes_of_one_at_a_time_and_one_cell_merges(tmp_path, tiny_lift_checkpoint,
                                                                                   ros_env, domain_id):
    annotation = annotate_sample(tmp_path / "annotation", size=224, env=ros_env)
    first = two_domains(domain_id)
    base = ["--task", "lift", "--checkpoint", str(tiny_lift_checkpoint), "--annotation", str(annotation),
            "--episodes", "1", "--sim", f"horizon={HORIZON}", "--domain-id", str(first), "--cell-timeout", "240"]
    two = ["--settings", "canonical", "camera-hard"]
    assert groot_eval(base + two + ["--jobs", "1", "--out", str(tmp_path / "serial")]) == 0
    assert groot_eval(base + two + ["--jobs", "2", "--out", str(tmp_path / "parallel")]) == 0
    for setting in ("canonical", "camera-hard"):
        serial, parallel = (json.loads((tmp_path / run / "cells" / "groot" / setting / "seed0.json").read_text())
                            for run in ("serial", "parallel"))
        assert serial["episodes"] == parallel["episodes"] and serial["spec"] == parallel["spec"]
    # one named cell, run on its own (as a scheduler's job would), joins the folder's table
    assert groot_eval(base + ["--settings", "background-easy", "--seeds", "1", "--out", str(tmp_path / "parallel")]) == 0
    table = (tmp_path / "parallel" / "table.md").read_text()
    assert table.splitlines()[0] == "| method | canonical | background-easy | camera-hard |"
    assert not list((tmp_path / "parallel").glob(".*.tmp"))   # reports written whole


def test_bad_arguments_are_refused_by_name(tmp_path, tiny_lift_checkpoint, capsys):
    assert groot_eval(["--checkpoint", str(tmp_path / "missing.pt"), "--annotation", str(tmp_path),
                       "--out", str(tmp_path / "o")]) == 2
    assert "missing.pt: not found" in capsys.readouterr().err
    assert groot_eval(["--task", "lift", "--checkpoint", str(tiny_lift_checkpoint), "--annotation", str(tmp_path),
                       "--out", str(tmp_path / "o")]) == 2
    assert "annotation.yaml: not found" in capsys.readouterr().err
    annotation = tmp_path / "annotation"
    annotation.mkdir()
    (annotation / "annotation.yaml").write_text("objects: []\n")
    base = ["--task", "lift", "--checkpoint", str(tiny_lift_checkpoint), "--annotation", str(annotation),
            "--out", str(tmp_path / "o")]
    assert groot_eval(base + ["--fault", "dropped-frames"]) == 2
    assert "--fault dropped-frames: a fault of when frames arrive; expected --clock realtime" in capsys.readouterr().err
    assert groot_eval(base + ["--clock", "realtime", "--policy", "clock_mode=lockstep"]) == 2
    assert "contradicts --clock realtime" in capsys.readouterr().err
    assert groot_eval(base + ["--fault", "depth-noise", "--sim", "depth_noise=0.01"]) == 2
    assert "set by --fault depth-noise already" in capsys.readouterr().err
    libero = ["--task", "libero_frying_pan"] + base[2:]
    assert groot_eval(libero + ["--settings", "canonical", "background-hard", "new-object"]) == 2
    assert ("--settings new-object: the libero_frying_pan stand-in has no such setting (expected "
            "canonical, background-easy, background-hard, camera-easy, camera-hard)") in capsys.readouterr().err
    assert groot_eval(base + ["--jobs", "2", "--clock", "realtime"]) == 2
    assert "a realtime cell measures the machine it runs on, so it runs alone" in capsys.readouterr().err
    assert groot_eval(base + ["--jobs", "0"]) == 2
    assert "--jobs 0 from --domain-id 150: expected 1..32 jobs" in capsys.readouterr().err
    assert groot_eval(base + ["--vos", "oracle", "--robot-model"]) == 2
    assert "--robot-model: tells the tabletop tracker the arm's pixels; expected --vos tabletop" in \
        capsys.readouterr().err
    three = ["--checkpoint"] + [str(tiny_lift_checkpoint)] * 3
    assert groot_eval(base + ["--seeds", "0", "1"] + three) == 2
    assert "--checkpoint: 3 given, expected 1 or one per --seeds entry (2)" in capsys.readouterr().err


def test_a_realtime_cell_with_a_fault_is_its_own_row(tmp_path, tiny_lift_checkpoint, ros_env, domain_id):
    """--clock realtime --fault NAME: the graph runs realtime with the fault's magnitudes, as method
    <method>+realtime+NAME beside the lockstep rows."""
    annotation = annotate_sample(tmp_path / "annotation", size=224, env=ros_env)
    out = tmp_path / "eval"
    assert groot_eval(["--task", "lift", "--checkpoint", str(tiny_lift_checkpoint), "--annotation", str(annotation),
                       "--episodes", "1", "--sim", "horizon=10", "--clock", "realtime", "--fault", "dropped-frames",
                       "--out", str(out), "--domain-id", str(domain_id), "--cell-timeout", "240"]) == 0
    cell = json.loads((out / "cells" / "groot+realtime+dropped-frames" / "canonical" / "seed0.json").read_text())
    assert cell["spec"]["sim_parameters"] == {"horizon": "10", "clock_mode": "realtime", "frame_drop": "0.2"}
    assert cell["spec"]["policy_parameters"] == {"clock_mode": "realtime"}
    episode = cell["episodes"][0]
    assert episode["steps"] == 10
    # the stand-in's own measure of the loop's latency, per episode: how old the applied commands' frames were
    assert 0 < episode["command_age_ms"] < 1000 and 0 <= episode["steps_one_command_pct"] <= 100, episode
    assert "groot+realtime+dropped-frames" in (out / "table.md").read_text()


def test_the_robot_model_cell_is_its_own_row_and_old_cells_keep_their_spec(tmp_path, tiny_lift_checkpoint, ros_env,
                                                                           domain_id):
    """--robot-model: vos_node runs with robot_model panda, as method <method>+robot-model; a cell's recorded spec
    names vos_parameters only when set (so the cells written before the field existed still resume)."""
    from groot_policy.evaluation import CellSpec
    annotation = annotate_sample(tmp_path / "annotation", size=224, env=ros_env)
    out = tmp_path / "eval"
    assert groot_eval(["--task", "lift", "--checkpoint", str(tiny_lift_checkpoint), "--annotation", str(annotation),
                       "--episodes", "1", "--sim", "horizon=10", "--robot-model", "--out", str(out),
                       "--domain-id", str(domain_id), "--cell-timeout", "240"]) == 0
    cell = json.loads((out / "cells" / "groot+robot-model" / "canonical" / "seed0.json").read_text())
    assert cell["spec"]["vos_parameters"] == {"robot_model": "panda"} and cell["episodes"][0]["steps"] == 10
    log = (out / "logs" / "groot+robot-model" / "canonical" / "seed0.log").read_text()
    assert "robot model panda" in log   # vos_node ran with it (a frame before the first joint state, a start-up
    # race of the subscriptions, is tracked without it and logged: never unanswered, so not asserted here)
    plain = CellSpec("groot", "lift", "canonical", 0, 20, "c.pt", "0" * 16, "a", "tabletop")
    assert "vos_parameters" not in plain.as_dict()
    assert "vos_node.robot_model" not in " ".join(plain.launch_command("groot_launch", tmp_path))


def test_a_cell_another_run_holds_is_not_run_twice(tmp_path, tiny_lift_checkpoint, capsys):
    import os
    import subprocess
    import sys
    out = tmp_path / "eval"
    annotation = tmp_path / "annotation"
    annotation.mkdir()
    (annotation / "annotation.yaml").write_text("objects: []\n")
    lock = out / "cells" / "groot" / "canonical" / "seed0.lock"
    lock.parent.mkdir(parents=True)
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        lock.write_text(str(holder.pid))
        argv = ["--task", "lift", "--checkpoint", str(tiny_lift_checkpoint), "--annotation", str(annotation),
                "--episodes", "1", "--settings", "canonical", "--out", str(out)]
        assert groot_eval(argv) == 1
        assert f"being run by groot_eval process {holder.pid}" in capsys.readouterr().err
        assert lock.read_text() == str(holder.pid) and not (out / "logs").exists()   # its log left alone
        assert not lock.with_name("seed0.failed.json").exists()   # busy elsewhere is no failure of the cell
    finally:
        holder.kill()
        holder.wait()
    from groot_policy.evaluation import cell_lock
    with cell_lock(lock.with_suffix(".json")):   # the holder is gone: its lock is taken over, then released
        assert lock.read_text() == str(os.getpid())
    assert not lock.exists()


def cell(method, setting, seed, successes, episodes=20, sha="c0"):
    return {"spec": {"method": method, "setting": setting, "seed": seed, "vos": "tabletop", "checkpoint": "c",
                     "checkpoint_sha256": sha},
            "episodes": [{"success": i < successes} for i in range(episodes)], "successes": successes,
            "wall_s": 60.0, "cpu_s": 90.0}


def test_summary_is_mean_and_std_over_seeds_in_the_paper_layout():
    cells = [cell("groot", "canonical", 0, 18), cell("groot", "canonical", 1, 16), cell("groot", "camera-hard", 0, 12),
             cell("baseline", "canonical", 0, 10),
             cell("trained", "canonical", 0, 14, sha="a"), cell("trained", "canonical", 1, 16, sha="b")]
    rows = {(r["method"], r["setting"]): r for r in summarize(cells)}
    assert rows[("groot", "canonical")]["rates"] == [0.9, 0.8]
    assert rows[("groot", "canonical")]["mean"] == pytest.approx(0.85)
    assert rows[("groot", "canonical")]["std"] == pytest.approx(0.05)
    table = markdown_table(list(rows.values()))
    assert table.splitlines()[0] == "| method | canonical | camera-hard |"
    assert "| groot | 85.0 ± 5.0 (1 model, 2 seeds × 20) | 60.0 ± 0.0 (1 seed × 20) |" in table
    assert "| baseline | 50.0 ± 0.0 (1 seed × 20) | — |" in table
    assert "| trained | 75.0 ± 5.0 (2 trained models × 20) | — |" in table   # the paper's protocol


def test_the_rgbd_baseline_runs_through_its_graph(tmp_path, ros_env, domain_id):
    """A tiny untrained RGB-D baseline checkpoint: groot_eval picks the rgbd graph (no VOS, no annotation)."""
    torch.manual_seed(0)
    checkpoint = tmp_path / "rgbd.pt"
    save_checkpoint(checkpoint, build_network(config_named("rgbd-cpu", gmm_hidden=(64, 64))), load_workspace())
    out = tmp_path / "eval"
    assert groot_eval(["--task", "lift", "--method", "rgbd-baseline", "--checkpoint", str(checkpoint), "--episodes",
                       "1", "--sim", f"horizon={HORIZON}", "--out", str(out), "--domain-id", str(domain_id),
                       "--cell-timeout", "240"]) == 0
    cell = json.loads((out / "cells" / "rgbd-baseline" / "canonical" / "seed0.json").read_text())
    assert cell["episodes"][0]["steps"] == HORIZON and cell["spec"]["graph"].endswith("closed_loop_rgbd.yaml")


def test_the_oracle_vos_closed_loop_answers_every_frame(tmp_path, tiny_lift_checkpoint, ros_env, domain_id):
    """/sim/masks and the rgbd frames come from different nodes: whichever arrives first, every frame is answered
    (the episode's first mask, fed before the frame re-primes the VOS, used to be dropped and stall the loop)."""
    annotation = annotate_sample(tmp_path / "annotation", size=224, env=ros_env)
    out = tmp_path / "eval"
    assert groot_eval(["--task", "lift", "--checkpoint", str(tiny_lift_checkpoint), "--annotation", str(annotation),
                       "--episodes", "2", "--vos", "oracle", "--sim", f"horizon={HORIZON}", "--out", str(out),
                       "--domain-id", str(domain_id), "--cell-timeout", "240"]) == 0
    # its own row by default: a tabletop run into the same folder keeps its cells
    cell = json.loads((out / "cells" / "groot+oracle-vos" / "canonical" / "seed0.json").read_text())
    assert [e["steps"] for e in cell["episodes"]] == [HORIZON, HORIZON] and cell["spec"]["vos"] == "oracle"
    log = (out / "logs" / "groot+oracle-vos" / "canonical" / "seed0.log").read_text()
    assert "no mask for this frame" not in log and "no /sim/masks mask arrived" not in log, log[-3000:]


def descendants(pid):
    from pathlib import Path
    children = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        children += [int(c) for c in (task / "children").read_text().split()]
    return children + [d for c in children for d in descendants(c)]


def alive(pid):
    from pathlib import Path
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "State:\tZ" not in status


@pytest.mark.parametrize("jobs", [1, 2])
def test_terminating_groot_eval_stops_its_graph(tmp_path, tiny_lift_checkpoint, ros_env, domain_id, jobs):
    import signal
    import subprocess
    import time
    from groot_common.runtime import resolve_executable
    annotation = annotate_sample(tmp_path / "annotation", size=224, env=ros_env)
    out = tmp_path / "eval"
    settings = ["canonical", "camera-hard"][:jobs]
    first = two_domains(domain_id)
    process = subprocess.Popen([resolve_executable("groot_policy", "groot_eval"), "--task", "lift", "--checkpoint",
                                str(tiny_lift_checkpoint), "--annotation", str(annotation), "--episodes", "1",
                                "--sim", "horizon=100000", "--out", str(out), "--domain-id", str(first),
                                "--settings", *settings, "--jobs", str(jobs)],
                               env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    logs = [out / "logs" / "groot" / setting / "seed0.log" for setting in settings]
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not all(log.is_file() and "episode 0 started" in log.read_text()
                                                  for log in logs):
        time.sleep(0.5)
    assert all(log.is_file() and "episode 0 started" in log.read_text() for log in logs)
    graph = descendants(process.pid)
    assert len(graph) >= 6 * jobs, graph   # per cell: the launcher and its five nodes
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) != 0
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and [p for p in graph if alive(p)]:
        time.sleep(0.5)
    assert [p for p in graph if alive(p)] == [], "graph processes left running"
    assert not list(out.glob("cells/**/seed*.json"))


def test_a_cell_calls_the_code_dirty_for_changed_code_not_for_rewritten_results(tmp_path):
    import subprocess
    from groot_policy.evaluation import code_version
    git = lambda *a: subprocess.run(["git", "-C", str(tmp_path), *a], check=True, capture_output=True)
    for name in ("src/node.py", "results/table.md"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("v1\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    clean = code_version(tmp_path)
    assert re.fullmatch(r"[0-9a-f]{40}", clean)
    (tmp_path / "results/table.md").write_text("v2\n")   # what groot_eval rewrites after each cell
    assert code_version(tmp_path) == clean
    (tmp_path / "src/node.py").write_text("v2\n")
    assert code_version(tmp_path) == clean + "+dirty"
    assert code_version(tmp_path / "not-a-checkout") == "unknown"


def test_faults_are_recorded_as_faults_not_as_results(tmp_path, tiny_lift_checkpoint, ros_env, domain_id, capsys):
    """A checkpoint of another task is refused before any graph runs; a cell whose graph fails is recorded as
    failed to run (not 0/N), shown so in the table, rerun on resume, and the run exits non-zero."""
    stack = groot_eval(["--task", "stack", "--checkpoint", str(tiny_lift_checkpoint), "--annotation",
                        str(tmp_path), "--out", str(tmp_path / "wrong")])
    assert stack == 2 and "trained for 1 object(s), task 'stack' has 2" in capsys.readouterr().err
    annotation = annotate_sample(tmp_path / "annotation", size=224, env=ros_env)
    out = tmp_path / "eval"
    argv = ["--task", "lift", "--checkpoint", str(tiny_lift_checkpoint), "--annotation", str(annotation),
            "--episodes", "1", "--sim", f"horizon={HORIZON}", "--out", str(out), "--domain-id", str(domain_id),
            "--cell-timeout", "240", "--policy", "trigger=sometimes"]   # policy_node refuses to start
    assert groot_eval(argv) == 1
    cell = out / "cells" / "groot" / "canonical" / "seed0.json"
    failed = out / "cells" / "groot" / "canonical" / "seed0.failed.json"
    assert not cell.exists() and failed.is_file()
    assert "failed to run (seed 0)" in (out / "table.md").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rows"] == [] and summary["failed_to_run"][0]["setting"] == "canonical"
    before = failed.stat().st_mtime_ns
    assert groot_eval(argv) == 1 and failed.stat().st_mtime_ns != before   # not reused: run again
