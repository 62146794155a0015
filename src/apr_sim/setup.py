"""ament_python / pip package apr_sim."""

from setuptools import find_packages, setup

PACKAGE = "apr_sim"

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
    # apr_sim.adapters.gym_env (gymnasium), apr_sim.vec.ray_vec_env (--env-backend ray) and
    # apr_sim.batched.warp_env (--env-backend warp)
    extras_require={
        "gym": ["gymnasium==1.4.0"],
        "ray": ["ray==2.60.0"],
        "warp": ["mujoco-warp==4.0.0", "warp-lang==1.20.1"],
    },
    zip_safe=False,
    maintainer="APR Pianist maintainers",
    maintainer_email="maintainers@apr-pianist.dev",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "piano_sim = apr_sim.serve.piano_sim:main",
            "policy_server = apr_sim.serve.policy_server:main",
            "hand_mirror = apr_sim.serve.hand_mirror:main",
        ],
    },
)
