"""The one thing pyproject.toml cannot say: the repository's ``scenes/`` ships inside the package.

The shipped splits live at the top of the repository (where users and ``eme-nav generate
--splits`` find them); a wheel carries them as ``eme_nav/_scenes`` so that ``eval --scenes test``
works from any directory after ``pip install .`` (see ``eme_nav.scene.catalog.shipped_scenes_dir``).
"""

from setuptools import find_packages, setup

setup(
    packages=find_packages(include=["eme_nav", "eme_nav.*"]) + ["eme_nav._scenes"],
    package_dir={"eme_nav._scenes": "scenes"},
    package_data={"eme_nav._scenes": ["manifest.json", "*/*/*"], "eme_nav.scene": ["splits/*.txt"]},
)
