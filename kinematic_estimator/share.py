"""The package's own files (``config/estimator.yaml``, ``config/scenario.yaml``), found one way.

:func:`config_file` looks, in this order, in

1. the source tree this module runs from (a checkout: ``<root>/config``, beside ``package.xml``);
2. the installed ``share/kinematic_estimator/config``, wherever :func:`msg_tools.ament.share_directories`
   finds it: the ament index (a sourced colcon workspace or ROS install), then
   ``<prefix>/share/kinematic_estimator`` for ``AMENT_PREFIX_PATH``, ``sys.prefix`` (``pip install``
   into a venv, activated or not, without ``AMENT_PREFIX_PATH``) and the install prefix of this very
   package (an unsourced colcon install).

``setup.py`` installs ``config/*.yaml`` into ``share/kinematic_estimator/config``, for both ``pip`` and
``colcon build``.
"""

from __future__ import annotations

from pathlib import Path

from msg_tools.ament import share_directories

__all__ = ["PACKAGE", "config_file", "source_root"]

PACKAGE = "kinematic_estimator"
_SOURCE_ROOT = Path(__file__).resolve().parents[1]


def source_root() -> Path | None:
    """The checkout this code runs from (the folder of ``package.xml``), or None when installed."""
    return _SOURCE_ROOT if (_SOURCE_ROOT / "package.xml").is_file() else None


def _config_directories() -> list[Path]:
    dirs = []
    if (_SOURCE_ROOT / "package.xml").is_file():
        dirs.append(_SOURCE_ROOT / "config")
    dirs += [share / "config" for share in share_directories(PACKAGE)]
    return list(dict.fromkeys(dirs))


def config_file(name: str) -> Path:
    """The path of ``config/<name>`` of this package (e.g. ``estimator.yaml``).

    Raises:
        FileNotFoundError: in none of the places above (the message lists them).
    """
    candidates = [directory / name for directory in _config_directories()]
    for path in candidates:
        if path.is_file():
            return path
    looked = ", ".join(str(p.parent) for p in candidates)
    raise FileNotFoundError(f"config/{name} of {PACKAGE} not found (looked in {looked}); is the package installed?")
