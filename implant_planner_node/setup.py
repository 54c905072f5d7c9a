from setuptools import setup

package_name = "implant_planner_node"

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
    description="IMPLANT planner node: decision-time planning and the baselines over implant_core",
    license="MIT",
    entry_points={
        "console_scripts": [
            "implant_planner_node = implant_planner_node.planner_node:main",
        ],
    },
)
