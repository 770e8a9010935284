# The rewrite rules live in rules/ at the top of the repository (data, not code); they are
# shipped as the package ppme_rules so an installed ppme finds them without the repository.
from setuptools import find_packages, setup

setup(
    packages=find_packages(include=["ppme_analysis*", "ppme_runtime*"]) + ["ppme_rules"],
    package_dir={"ppme_rules": "rules"},
    package_data={"ppme_rules": ["*.rules", "*.md"], "ppme_analysis": ["*.lark", "data/*"],
                  "ppme_analysis.syntax": ["*.lark"]},  # .lark: the grammar, needed by non-editable installs
)
