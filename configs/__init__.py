"""Default YAML configuration shipped with lastmeter.

Every number a user may tune lives in one of these files; the command line tools load them and
apply ``--set key=value`` overrides on top.
"""

from importlib import resources
from pathlib import Path


def default_config_path(name: str) -> Path:
    """Path of a shipped config file, e.g. ``default_config_path("export")``."""
    path = resources.files(__name__) / f"{name}.yaml"
    return Path(str(path))
