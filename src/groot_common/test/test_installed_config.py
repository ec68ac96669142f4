"""The configuration installed to share/groot_common/config: found outside the checkout, the same files."""

import subprocess
from pathlib import Path

import pytest

from groot_common.config_files import find_config, installed_config_dir
from groot_common.runtime import resolve_executable

REPO = Path(__file__).resolve().parents[3]


def test_every_config_file_is_installed_unchanged():
    installed = installed_config_dir()
    shipped = sorted(p.relative_to(REPO / "config") for p in (REPO / "config").rglob("*") if p.is_file())
    assert shipped and all((installed / p).read_bytes() == (REPO / "config" / p).read_bytes() for p in shipped)


def test_outside_the_checkout_graphs_are_found_by_path_or_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    installed = installed_config_dir()
    assert find_config("config/graphs/closed_loop.yaml") == installed / "graphs" / "closed_loop.yaml"
    assert find_config("closed_loop") == installed / "graphs" / "closed_loop.yaml"
    assert find_config("policy_node.yaml") == installed / "policy_node.yaml"
    with pytest.raises(ValueError, match=r"nope: no such file here, nor installed in .*share/groot_common/config"):
        find_config("nope")
    run = subprocess.run([resolve_executable("groot_common", "groot_launch"), "talker_listener", "--dry-run"],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert f"--params-file {installed / 'talker_listener.yaml'}" in run.stdout
