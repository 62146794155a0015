"""ament_python / pip package apr_learning."""

from setuptools import find_packages, setup

PACKAGE = "apr_learning"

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
    # the experiment grid and the env workers on a Ray cluster (--ray, --env-backend ray)
    extras_require={"ray": ["ray==2.60.0"]},
    zip_safe=False,
    maintainer="APR Pianist maintainers",
    maintainer_email="maintainers@apr-pianist.dev",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "apr_dataset = apr_learning.dataset.build:main",
            "apr_train = apr_learning.train:main",
            "apr_export = apr_learning.rl.export:main",
            "apr_evaluate = apr_learning.eval.evaluate:main",
            "apr_metrics = apr_learning.eval.metrics:main",
        ],
    },
)
