from setuptools import find_packages, setup

package_name = "vibr_params"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="VIBR-ROS maintainers",
    maintainer_email="maintainers@vibr-ros.org",
    description="A node's parameters as one dataclass: ROS declarations, descriptions and YAML defaults from it.",
    license="Apache-2.0",
    python_requires=">=3.10",
)
