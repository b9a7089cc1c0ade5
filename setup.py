"""ament_python build of dadt_ros: ``colcon build`` on a ROS 2 machine, ``pip install -e .`` in a venv."""

from glob import glob

from setuptools import find_packages, setup

package_name = "dadt_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=[package_name, f"{package_name}.*"]),
    package_data={package_name: ["models/pretrained/*.pt", "models/pretrained/*.md"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", glob("config/*.yaml") + glob("config/*.xml")),
        (f"share/{package_name}/config/models", glob("config/models/*.yaml")),
        (f"share/{package_name}/launch", glob("launch/*.launch.py")),
        (f"share/{package_name}/rviz", glob("rviz/*.rviz")),
        (f"share/{package_name}/bags", glob("bags/*.mcap") + glob("bags/*.md")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="dadt_ros developers",
    maintainer_email="dadt-ros@example.com",
    description="Online few-shot domain adaptation (DADT) of LiDAR 3D object detectors for ROS 2.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "dadt = dadt_ros.cli:main",
            "inference_node = dadt_ros.nodes.inference_node:main",
            "adaptation_node = dadt_ros.nodes.adaptation_node:main",
            "replay = dadt_ros.commands.replay:main",
            "record = dadt_ros.commands.record:main",
        ],
    },
)
