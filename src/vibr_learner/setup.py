from glob import glob

from setuptools import find_packages, setup

package_name = "vibr_learner"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml") + glob("config/*.xml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="VIBR-ROS maintainers",
    maintainer_email="maintainers@vibr-ros.org",
    description="VIBR-SAC learner, policy node, MCAP recording and curriculum evaluation.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "train = vibr_learner.nodes.learner:main",
            "policy = vibr_learner.nodes.policy:main",
            "record = vibr_learner.nodes.recorder:main",
            "evaluate = vibr_learner.evaluation.cli:main",
        ],
    },
)
