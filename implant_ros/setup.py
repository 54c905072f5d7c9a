from setuptools import setup

DESCRIPTION = (
    "ROS 2 leaf library of the IMPLANT stack: topic names, QoS profiles, conversions, node runner, "
    "parameter specs, lifecycle and diagnostics helpers"
)
package_name = "implant_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=[package_name],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="IMPLANT maintainers",
    maintainer_email="implant@example.com",
    description=DESCRIPTION,
    license="MIT",
    entry_points={
        "console_scripts": [

        ],
    },
)
