"""Package discovery that pyproject.toml cannot express: ``baselines/`` at the top
of the repository installs as ``callibench.baselines`` so no bare ``baselines``
module lands in site-packages."""

from setuptools import find_packages, setup

packages = ["callibench"] + [f"callibench.{p}" for p in find_packages("callibench")]
packages += ["callibench.baselines"] + [f"callibench.baselines.{p}" for p in find_packages("baselines")]

setup(
    packages=packages,
    package_dir={"callibench": "callibench", "callibench.baselines": "baselines"},
)
