from glob import glob

from setuptools import find_packages, setup

package_name = "vibr_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="VIBR-ROS maintainers",
    maintainer_email="maintainers@vibr-ros.org",
    description="Multi-camera dm_control simulator with distraction observers, as a ROS 2 node.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "sim = vibr_sim.node:main",
        ],
    },
)
