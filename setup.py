"""Packaging beyond pyproject.toml: the PATO parameters ship with the package.

``data/params`` stays the one copy of the parameter files; it is mapped onto the
package ``tmd.pato_params`` (package data, found with importlib.resources), so
that ``tmd`` finds the rig's parameters from any folder and ``--params DIR``
overrides them.
"""

from setuptools import find_packages, setup

setup(
    packages=find_packages(include=["tmd", "tmd.*"]) + ["tmd.pato_params"],
    package_dir={"tmd.pato_params": "data/params"},
    package_data={"tmd.pato_params": ["*.toml"]},
)
