"""A node's parameter defaults from its package's YAML file, the one place they are written.

The nodes of vibr_sim and vibr_learner declare their parameters with these values, so the YAML
file under ``config/`` (installed to ``share/<package>/config/``) is what a user reads and edits.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable

import yaml


def load_node_defaults(package: str, file_name: str, source_config_dir: Path, names: Iterable[str]) -> dict[str, Any]:
    """The ``/**: ros__parameters`` of ``config/<file_name>``: from the package's installed share
    folder, else ``source_config_dir`` (a source checkout). Every name in ``names`` must have one."""
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory(package)) / "config" / file_name
    except (ImportError, LookupError):
        path = Path(source_config_dir) / file_name
    values = yaml.safe_load(path.read_text())["/**"]["ros__parameters"]
    missing = sorted(set(names) - set(values))
    if missing:
        raise RuntimeError(f"{path} lacks defaults for {missing}")
    return values
