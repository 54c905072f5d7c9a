from setuptools import setup

package_name = "implant_sim_node"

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
    description="MuJoCo simulator node of the IMPLANT stack (Hopper, HalfCheetah, Walker2d), lockstep or real time",
    license="MIT",
    entry_points={
        "console_scripts": [
            "implant_sim_node = implant_sim_node.sim_node:main",
        ],
    },
)
