import os

from setuptools import find_packages, setup

PACKAGE = "groot_common"


def config_files():
    """The project's config/ (parameter files, graphs, the Fast DDS profile; ``config`` here is a link to it) as
    share/groot_common/config/..., where an installed groot_launch / groot_eval finds it through the ament index."""
    entries = []
    for folder, _, files in sorted(os.walk("config")):
        wanted = sorted(os.path.join(folder, f) for f in files if f.endswith((".yaml", ".xml")))
        if wanted:
            entries.append((os.path.join("share", PACKAGE, folder), wanted))
    return entries

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["data/*.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *config_files(),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="groot-ros developers",
    description="groot-ros plumbing: runtime, topic contract, messages, sync, bags, robot contract, launcher",
    license="MIT",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "groot_launch = groot_common.launcher:main",
            "groot_bag = groot_common.bag_tool:main",
            "talker = groot_common.nodes.talker:main",
            "listener = groot_common.nodes.listener:main",
        ],
        # Test fixtures (fresh rclpy Context, unique domain id, node subprocesses) for every package's tests.
        "pytest11": ["groot_ros = groot_common.testing"],
    },
)
