import sys
from glob import glob

from setuptools import Extension, find_packages, setup

package_name = "tendon_arm_ros"


def compiled_kernel() -> list:
    """The driver's compiled 1 kHz tick (hardware/_kernel.pyx), where Cython and a C
    compiler are there; optional: without it the pure-Python tick runs (the reference)."""
    try:
        from Cython.Build import cythonize
    except ImportError:
        print("tendon_arm_ros: Cython is not installed: the driver's compiled kernel is not "
              "built (the pure-Python tick runs)", file=sys.stderr)
        return []
    # -ffp-contract=off: no fused multiply-add, each rounding is the Python reference's
    kernel = Extension(package_name + ".hardware._kernel",
                       ["tendon_arm_ros/hardware/_kernel.pyx"],
                       extra_compile_args=["-O2", "-ffp-contract=off"], optional=True)
    return cythonize([kernel], build_dir="build/cython", quiet=True,
                     compiler_directives={"language_level": 3})


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/robots", glob("config/robots/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    # What the code imports at run time (package.xml's exec_depend names the same for
    # rosdep); ROS itself (rclpy, the message packages) comes from ROS, not from here.
    install_requires=[
        "setuptools",
        "numpy>=1.26",
        "scipy>=1.11",
        "pyserial>=3.5",
        "PyYAML>=6.0",
        "rosbags>=0.10",
        "matplotlib>=3.8",
        "joblib>=1.3",
        "tqdm>=4.66",
        "cobs>=1.2",
        "viser>=1.1.1",
    ],
    extras_require={"dask": ["dask[distributed]>=2024.1"]},  # tendon-arm prove --backend dask
    ext_modules=compiled_kernel(),
    zip_safe=False,
    maintainer="tendon_arm_ros maintainers",
    maintainer_email="maintainers@tendon-arm.dev",
    description="Mechanics, driver, mock, FK/IK nodes and a mismatch doctor for a tendon arm.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "tendon-arm = tendon_arm_ros.cli:main",
            "driver_node = tendon_arm_ros.nodes.driver_node:main",
            "mock_hardware_node = tendon_arm_ros.nodes.mock_hardware_node:main",
            "fk_node = tendon_arm_ros.nodes.fk_node:main",
            "ik_node = tendon_arm_ros.nodes.ik_node:main",
            "bringup = tendon_arm_ros.nodes.bringup:main",
        ],
    },
)
