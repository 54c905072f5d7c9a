from setuptools import setup

package_name = "implant_perturbation_node"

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
    description="Perturbation node: motor noise, transition noise and causal-confusion nuisances",
    license="MIT",
    entry_points={
        "console_scripts": [
            "implant_perturbation_node = implant_perturbation_node.perturbation_node:main",
        ],
    },
)
