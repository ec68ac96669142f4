"""The repository's structure as a contract: no import circles between the project's modules, none dodged by an
import inside a function, the packages' dependency direction, and nothing that points outside the repository."""

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("groot_common", "groot_perception", "groot_policy", "groot_bridge")
#: which packages each one may import (the dependency direction; nothing imports groot_bridge but its tests)
MAY_IMPORT = {"groot_common": {"groot_common"},
              "groot_perception": {"groot_common", "groot_perception"},
              "groot_policy": {"groot_common", "groot_perception", "groot_policy"},
              "groot_bridge": {"groot_common", "groot_perception", "groot_bridge"}}


def project_modules():
    """{module name: path} of every module under src/<package>/<package>/."""
    modules = {}
    for package in PACKAGES:
        root = REPO / "src" / package
        for path in (root / package).rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return modules


def project_imports(path: Path, modules):
    """(module imported, line, at module level?) for each import of a project module in ``path``."""
    tree = ast.parse(path.read_text())
    top_level = {id(node) for node in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                     for a in node.names]
        else:
            continue
        for name in names:
            if name.split(".")[0] in PACKAGES:
                yield name, node.lineno, id(node) in top_level


def test_no_project_module_is_imported_inside_a_function():
    modules = project_modules()
    inside = [f"{path.relative_to(REPO)}:{line} imports {name}" for path in modules.values()
              for name, line, top in project_imports(path, modules) if not top]
    assert not inside, "\n".join(inside)


def test_the_project_modules_import_no_circle():
    modules = project_modules()
    graph = {m: {n for n, _, _ in project_imports(p, modules) if n in modules and n != m} for m, p in modules.items()}
    circles, state = [], {}

    def visit(module, trail):
        state[module] = "open"
        for other in sorted(graph[module]):
            if state.get(other) == "open":
                circles.append(" -> ".join(trail[trail.index(other):] + [other]))
            elif other not in state:
                visit(other, trail + [other])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not circles, "\n".join(circles)


def test_each_package_imports_only_the_packages_below_it():
    modules = project_modules()
    wrong = [f"{path.relative_to(REPO)}:{line} imports {name}" for module, path in modules.items()
             for name, line, _ in project_imports(path, modules)
             if name.split(".")[0] not in MAY_IMPORT[module.split(".")[0]]]
    assert not wrong, "\n".join(wrong)


def test_nothing_user_facing_points_outside_the_repository():
    pattern = re.compile(r"DESIGN\.md|DESIGN §|\.\./shared|notes/[\w-]+\.md")
    files = [REPO / "README.md", *(REPO / "docs").rglob("*.md"), *(REPO / "config").rglob("*.*"),
             *(p for p in (REPO / "src").rglob("*") if p.suffix in (".py", ".yaml", ".xml", ".md", ".cfg")),
             *(REPO / "scripts").glob("*"), *(REPO / "bench").glob("*.py"), *REPO.glob("requirements*"),
             REPO / "Makefile"]
    found = [f"{p.relative_to(REPO)}:{i}" for p in files for i, line in enumerate(p.read_text().splitlines(), 1)
             if pattern.search(line)]
    assert not found, "\n".join(found)


def committed_files(*roots):
    """The files git tracks under ``roots`` (every file there outside a git checkout)."""
    import subprocess
    listed = subprocess.run(["git", "-C", str(REPO), "ls-files", "-z", *roots], capture_output=True)
    if listed.returncode == 0:
        return [REPO / name for name in listed.stdout.decode().split("\0") if name]
    return [p for root in roots for p in (REPO / root).rglob("*") if p.is_file()]


def test_no_committed_result_carries_an_absolute_machine_path():
    pattern = re.compile(r"(?<![\w.])/(work|home|tmp|root|Users|mnt|opt)/")
    found = [str(p.relative_to(REPO)) for p in committed_files("results", "bench/results", "checkpoints")
             if p.suffix in (".json", ".md", ".csv", ".yaml", ".txt", ".log") and p.is_file()
             and pattern.search(p.read_text(errors="replace"))]
    assert not found, "\n".join(found)


def test_every_graph_that_records_requires_its_recorder():
    """A recorder that dies must stop the graph: what is not recorded is lost."""
    import yaml
    for graph in sorted((REPO / "config" / "graphs").glob("*.yaml")):
        for node in yaml.safe_load(graph.read_text())["nodes"]:
            if node["executable"] == "recorder_node":
                assert node.get("required"), f"{graph.name}: recorder {node['name']!r} is not required"
                assert node.get("stop_last"), f"{graph.name}: recorder {node['name']!r} stops with the others"


#: rosdep keys of the third-party modules the packages import (ROS message packages are their own keys).
ROSDEP_KEYS = {"numpy": "python3-numpy", "yaml": "python3-yaml", "cv2": "python3-opencv", "torch": "python3-torch",
               "h5py": "python3-h5py", "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm"}
ROS_PACKAGES = {"rclpy", "ament_index_python", "builtin_interfaces", "std_msgs", "std_srvs", "sensor_msgs",
                "geometry_msgs", "diagnostic_msgs", "rcl_interfaces", "rosgraph_msgs"}


def test_package_xml_declares_what_each_package_imports():
    """`rosdep install` brings what the code imports (pip-only ones are named in a comment of package.xml)."""
    from xml.etree import ElementTree
    for package in PACKAGES:
        document = ElementTree.parse(REPO / "src" / package / "package.xml")
        declared = {e.text for e in document.getroot() if e.tag in ("depend", "exec_depend")}
        imported = set()
        for path in (REPO / "src" / package / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    imported |= {a.name.split(".")[0] for a in node.names}
                elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    imported.add(node.module.split(".")[0])
        needed = {ROSDEP_KEYS[m] for m in imported if m in ROSDEP_KEYS} | (imported & ROS_PACKAGES)
        needed |= {p for p in imported & set(PACKAGES) if p != package}
        assert needed <= declared, (package, sorted(needed - declared))
