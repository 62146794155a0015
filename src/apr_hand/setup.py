"""ament_python / pip package apr_hand."""

from setuptools import find_packages, setup

PACKAGE = "apr_hand"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    include_package_data=True,
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="APR Pianist maintainers",
    maintainer_email="maintainers@apr-pianist.dev",
    license="Apache-2.0",
)
