"""Package discovery under one import name.

The sub-packages stay at the repository's top level (``models/``, ``optimizers/``, ``study/``,
``reports/``) and install as ``suspension_study.models`` and so on, so nothing generic lands in
site-packages. Sub-packages are discovered, never listed by hand, so a new one cannot be left
out of a non-editable install. The links ``suspension_study/models -> ../models`` and so on
are for editors and readers (docs/ARCHITECTURE.md); this mapping does not need them.
"""

from setuptools import find_packages, setup

TOP = ("models", "optimizers", "study", "reports")

packages = ["suspension_study"]
package_dir = {"suspension_study": "suspension_study"}
for top in TOP:
    for sub in [top, *(f"{top}.{p}" for p in find_packages(where=top))]:
        name = f"suspension_study.{sub}"
        packages.append(name)
        package_dir[name] = sub.replace(".", "/")

setup(packages=packages, package_dir=package_dir)
