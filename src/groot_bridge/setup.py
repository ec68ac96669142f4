from setuptools import find_packages, setup

PACKAGE = "groot_bridge"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="groot-ros developers",
    description="GROOT bridge: robosuite stand-in, expert teleop, recorder, bag player, arm adapter",
    license="MIT",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "sim_bridge_node = groot_bridge.nodes.sim_bridge_node:main",
            "expert_teleop_node = groot_bridge.nodes.expert_teleop_node:main",
            "recorder_node = groot_bridge.nodes.recorder_node:main",
            "bag_player = groot_bridge.nodes.bag_player_node:main",
            "arm_adapter_node = groot_bridge.nodes.arm_adapter_node:main",
            "groot_episode = groot_bridge.episode_tool:main",
            "groot_calibrate = groot_bridge.calibrate_tool:main",
        ],
    },
)
