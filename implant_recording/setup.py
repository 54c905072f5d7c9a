from setuptools import setup

DESCRIPTION = (
    "Recording and live view of the IMPLANT stack: the recorder node (rosbag2-layout MCAP), the Foxglove "
    "bridge node (WebSocket) and implant-bag (info, report, play)"
)
package_name = "implant_recording"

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
            "implant_recorder = implant_recording.recorder:main",
            "implant_foxglove_bridge = implant_recording.bridge:main",
            "implant-bag = implant_recording.cli:main",
        ],
        # implant-train demos --from-bag finds the bag reader here (training does not import ROS).
        "implant.demonstration_readers": [
            "mcap = implant_recording.demonstrations:demonstrations_from_recordings",
        ],
    },
)
