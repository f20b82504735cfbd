"""Where the shipped experiment files are: :func:`config_dir` (the ``config/`` folder of YAML files) and
:func:`resolve_config` (a shipped name such as ``"paper_flight"``, or a path, -> the file)."""

from __future__ import annotations

import os
from pathlib import Path

from bpe_quadrotor_ros.errors import ConfigError

PACKAGE = "bpe_quadrotor_ros"


def config_dir() -> Path:
    """The shipped ``config/`` folder.

    The ``config/`` beside the imported package when running from a source checkout (so the files match the code
    in use), else the installed ``share/bpe_quadrotor_ros/config`` (found through ament_index_python).
    """
    source = Path(__file__).resolve().parents[2] / "config"  # the checkout root's config/
    if source.is_dir() and (source.parent / "package.xml").is_file():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory  # lazy: optional outside ROS

        share = Path(get_package_share_directory(PACKAGE)) / "config"
    except Exception:  # noqa: BLE001 - not installed, no AMENT_PREFIX_PATH, or no ament_index_python at all
        return source
    return share if share.is_dir() else source


def resolve_config(name_or_path: str) -> Path:
    """``"paper_flight"`` or ``"paper_flight.yaml"`` -> the shipped file; anything else is a path.

    Raises:
        ConfigError: neither a shipped config nor an existing file (listing the shipped configs).
    """
    if os.sep not in name_or_path and "/" not in name_or_path:
        stem = name_or_path.removesuffix(".yaml")
        shipped = config_dir() / f"{stem}.yaml"
        if stem and shipped.is_file():
            return shipped
    p = Path(name_or_path).expanduser()
    if p.is_file():
        return p
    names = sorted(f.stem for f in config_dir().glob("*.yaml"))
    raise ConfigError(f"{name_or_path}: no such config file; shipped configs: {', '.join(names) or '(none)'}")
