from setuptools import setup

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
    description="ROS 2 side shared by the IMPLANT nodes: message conversions, QoS profiles, node runner",
    license="MIT",
    entry_points={
        "console_scripts": [
            "implant_recorder = implant_ros.recorder:main",
            "implant-bag = implant_ros.bag:main",
            "implant-run = implant_ros.launcher:main",
        ],
    },
)
