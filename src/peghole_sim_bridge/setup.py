
from setuptools import find_packages, setup

package_name = "peghole_sim_bridge"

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
    description="MuJoCo stand-in for a UR3 cell: UR3 arm, FT300 sensor, gripper, wrist camera, five peg/hole shapes, scripted teacher, and a bridge node on the UR driver's topics.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'sim_bridge = peghole_sim_bridge.node:main'
        ],
    },
)
