"""ament_python / pip package apr_capture."""

from setuptools import find_packages, setup

PACKAGE = "apr_capture"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    include_package_data=True,
    package_data={PACKAGE: ["web/*.html", "web/*.js"]},
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="APR Pianist maintainers",
    maintainer_email="maintainers@apr-pianist.dev",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "quest_bridge = apr_capture.quest_bridge:main",
            "capture_replay = apr_capture.capture_replay:main",
            "reference_recorder = apr_capture.reference_recorder:main",
            "synthetic_capture = apr_capture.synthetic_capture:main",
            "bag_repair = apr_capture.bag_repair:main",
            "hand_markers = apr_capture.hand_markers:main",
        ],
    },
)
