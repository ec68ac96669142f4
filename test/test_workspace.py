"""The workspace builds both ways: colcon (the `ros2 run` layout) and pip (console scripts)."""

import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from groot_common.runtime import resolve_executable

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("groot_common", "groot_perception", "groot_policy", "groot_bridge")


def console_scripts(package):
    return sorted(ep.name for ep in metadata.distribution(package).entry_points if ep.group == "console_scripts")


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory):
    base = tmp_path_factory.mktemp("colcon")
    result = subprocess.run(["bash", str(REPO / "scripts" / "colcon_build.sh"), str(base / "build"),
                             str(base / "install")], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return base / "install"


def test_every_package_has_the_ament_python_layout():
    for package in PACKAGES:
        root = REPO / "src" / package
        for relative in ("package.xml", "setup.py", "setup.cfg", f"resource/{package}", f"{package}/__init__.py",
                         "test"):
            assert (root / relative).exists(), f"{package}: missing {relative}"
        assert "<build_type>ament_python</build_type>" in (root / "package.xml").read_text()
        assert f"install_scripts=$base/lib/{package}" in (root / "setup.cfg").read_text()


@pytest.mark.parametrize("package", PACKAGES)
def test_pip_install_gives_every_console_script(package):
    bin_dir = Path(sys.executable).parent
    for script in console_scripts(package):
        assert os.access(bin_dir / script, os.X_OK), f"{package}: console script {script} missing in {bin_dir}"


def test_colcon_build_installs_every_node_executable(colcon_install):
    for package in PACKAGES:
        lib = colcon_install / package / "lib" / package
        installed = sorted(p.name for p in lib.iterdir()) if lib.is_dir() else []
        assert installed == console_scripts(package), f"{package}: {installed}"
        assert (colcon_install / package / "share" / "ament_index" / "resource_index" / "packages" / package).exists()
        assert (colcon_install / package / "share" / package / "package.xml").exists()


def test_colcon_built_node_runs_as_ros2_run_finds_it(colcon_install, ros_env):
    site = f"lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages"
    env = dict(ros_env)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(colcon_install / p) for p in PACKAGES] + [sys.prefix])
    env["PYTHONPATH"] = os.pathsep.join(str(colcon_install / p / site) for p in PACKAGES)
    locate = ("from groot_common.runtime import resolve_executable;"
              "print(resolve_executable('groot_common', 'talker'))")
    found = subprocess.run([sys.executable, "-c", locate], env=env, capture_output=True, text=True, timeout=60)
    assert found.stdout.strip() == str(colcon_install / "groot_common" / "lib" / "groot_common" / "talker"), found.stderr
    run = subprocess.run([found.stdout.strip(), "--ros-args", "-p", "count:=3", "-p", "rate_hz:=50.0"], env=env,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    # The built copy, not the venv's, was imported.
    check = subprocess.run([sys.executable, "-c", "import groot_bridge; print(groot_bridge.__file__)"], env=env,
                           capture_output=True, text=True, timeout=60)
    assert check.stdout.startswith(str(colcon_install)), check.stdout


def test_executables_resolve_to_console_scripts_without_an_ament_index():
    assert resolve_executable("groot_common", "talker") == str(Path(sys.executable).parent / "talker")
    with pytest.raises(FileNotFoundError, match="no executable 'nope' for package 'groot_bridge'"):
        resolve_executable("groot_bridge", "nope")
