"""Where a ROS package's ``share/`` directory is, with or without a sourced ROS environment.

:func:`share_directories` lists the candidates, most specific first: the ament index
(``ament_index_python.get_package_share_directory``, which reads ``AMENT_PREFIX_PATH`` -- a
sourced colcon workspace or ROS install), then ``<prefix>/share/<package>`` for every prefix of
``AMENT_PREFIX_PATH``, for ``sys.prefix`` and ``sys.base_prefix`` (a ``pip install`` puts a
package's ``data_files`` there: a plain, activated venv needs no ``AMENT_PREFIX_PATH``), and for
the ancestors of the installed Python package (an unsourced colcon install:
``install/<pkg>/lib/python3.X/site-packages/<pkg>`` lies below ``install/<pkg>/share/<pkg>``).
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

__all__ = ["share_directories"]

_ANCESTORS = 6  # site-packages/<pkg> -> python3.X -> lib -> <prefix>: well within this many levels


def share_directories(package: str) -> list[Path]:
    """Candidate ``share/<package>`` directories, most specific first (they need not exist)."""
    roots: list[Path] = []
    try:
        from ament_index_python.packages import get_package_share_directory

        roots.append(Path(get_package_share_directory(package)))
    except Exception:  # not installed, not in the index, or AMENT_PREFIX_PATH unset
        pass
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes += [sys.prefix, sys.base_prefix]
    spec = importlib.util.find_spec(package) if package.isidentifier() else None
    for location in (spec.submodule_search_locations or []) if spec else []:
        prefixes += [str(p) for p in Path(location).resolve().parents][:_ANCESTORS]
    roots += [Path(prefix) / "share" / package for prefix in prefixes]
    return list(dict.fromkeys(roots))
