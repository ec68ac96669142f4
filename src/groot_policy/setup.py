from setuptools import find_packages, setup

PACKAGE = "groot_policy"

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
    description="GROOT policy: model, dataset, training, bag-to-dataset, policy node",
    license="MIT",
    tests_require=["pytest"],
    entry_points={"console_scripts": ["groot_bag2dataset = groot_policy.bag2dataset:main",
                                      "groot_train = groot_policy.train:main",
                                      "policy_node = groot_policy.nodes.policy_node:main",
                                      "groot_eval = groot_policy.evaluation:main",
                                      "groot_export = groot_policy.export:main"]},
)
