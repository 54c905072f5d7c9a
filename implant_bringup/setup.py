from glob import glob

from setuptools import setup

DESCRIPTION = (
    "Bringup of the IMPLANT stack: run configuration, lifecycle manager, launcher (implant-run), "
    "in-process stack, configs and parameter files"
)
package_name = "implant_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=[package_name],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/params", glob("params/*.yaml")),
        # The shipped model bundles (models/ of the repository, linked here), for a colcon install.
        *[("share/" + package_name + "/" + folder, glob(folder + "/*.*"))
          for folder in sorted({p.rsplit("/", 1)[0] for p in glob("models/**/*.*", recursive=True)})],
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="IMPLANT maintainers",
    maintainer_email="implant@example.com",
    description=DESCRIPTION,
    license="MIT",
    entry_points={
        "console_scripts": [
            "implant-run = implant_bringup.launcher:main",
        ],
    },
)
