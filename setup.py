"""Package discovery that pyproject.toml cannot express: ``baselines/`` at the top
of the repository installs as ``callibench.baselines`` so no bare ``baselines``
module lands in site-packages."""

from setuptools import find_namespace_packages, setup

# Namespace discovery so data-only folders (callibench/assets/enc, a method's weights) are
# declared packages and their files ship as package data without setuptools warnings.
_SKIP = ["*__pycache__*", "*.egg-info*"]
packages = ["callibench"] + [f"callibench.{p}" for p in find_namespace_packages("callibench", exclude=_SKIP)]
packages += ["callibench.baselines"] + [f"callibench.baselines.{p}" for p in find_namespace_packages("baselines", exclude=_SKIP)]

setup(
    packages=packages,
    package_dir={"callibench": "callibench", "callibench.baselines": "baselines"},
)
