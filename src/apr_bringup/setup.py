"""ament_python package apr_bringup: launch files and their YAML parameter files (no Python modules)."""

from glob import glob

from setuptools import setup

PACKAGE = "apr_bringup"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/launch", sorted(glob("launch/*.launch.py"))),
        ("share/" + PACKAGE + "/config", sorted(glob("config/*.yaml"))),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="APR Pianist maintainers",
    maintainer_email="maintainers@apr-pianist.dev",
    license="Apache-2.0",
)
