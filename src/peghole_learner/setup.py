
from setuptools import find_packages, setup

package_name = "peghole_learner"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    package_data={package_name: ["assets/*", "assets/**/*"]},
    include_package_data=True,
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="peghole developers",
    maintainer_email="dev@peghole.invalid",
    description="Demonstrations, PoWER/iPoWER/gPoWER, Algorithm 1, skill library; learner node and the peghole command line.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'peghole = peghole_learner.cli:main',
            'demo_recorder = peghole_learner.recorder_node:main',
            'learner = peghole_learner.learner_node:main',
        ],
    },
)
