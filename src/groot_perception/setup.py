from setuptools import find_packages, setup

PACKAGE = "groot_perception"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["data/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="groot-ros developers",
    description="GROOT perception: VOS, annotation, correspondence, calibration, point clouds",
    license="MIT",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "rgbd_node = groot_perception.nodes.rgbd_node:main",
            "realsense_node = groot_perception.nodes.realsense_node:main",
            "pointcloud_node = groot_perception.nodes.pointcloud_node:main",
            "vos_node = groot_perception.nodes.vos_node:main",
            "groot_annotate = groot_perception.annotate_tool:main",
            "groot_correspond = groot_perception.correspond_tool:main",
        ],
    },
)
