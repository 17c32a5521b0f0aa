
from setuptools import find_packages, setup

package_name = "peghole_dmp"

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
    description="Dynamic movement primitives, admittance control, UR3 inverse kinematics and ruckig smoothing; skill execution node.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "skill_executor = peghole_dmp.node:main",
        ],
    },
)
