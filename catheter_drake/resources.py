"""The shipped models (catheters, environments, scenarios, device and teleop files) as
package data, found through :mod:`importlib.resources`. In the repository they live in
``models/``; the build maps that folder to the package ``catheter_drake.models``, so an
editable and a wheel install read the same files."""
from __future__ import annotations

from importlib.resources import files
from pathlib import Path

__all__ = ["models_dir", "model_path"]


def models_dir() -> Path:
    """The folder of the shipped models (``models/`` of the repository)."""
    return Path(str(files("catheter_drake.models")))


def model_path(*parts: str) -> Path:
    """A shipped model file or folder, e.g. ``model_path("catheters", "paper_catheter.yaml")``."""
    return models_dir().joinpath(*parts)
