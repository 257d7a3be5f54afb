"""Where the package's data files are: scenes, vessel blob sets, command profiles, launch and RViz files.

The same files are found however the package was installed:

* **source tree** (a checkout, or ``pip install -e``): ``<checkout>/config/...``;
* **pip install .** (a venv, ``--user``, ``/usr/local``): ``data_files`` go to ``<prefix>/share/catheter_sim_ros``,
  where ``<prefix>`` is the prefix this module was installed under (``<prefix>/lib/pythonX.Y/site-packages``);
* **colcon build** (with or without ``--symlink-install``): ``install/catheter_sim_ros/share/catheter_sim_ros``,
  found through the module's own prefix as above, or through the ament index (``AMENT_PREFIX_PATH``, which
  ``install/setup.bash`` sets), the way ``ament_index_python.get_package_share_directory`` finds it;
* anywhere else: the directories in ``CATHETER_SIM_SCENE_PATH`` (scenes only; first, so a user's scene of the
  same name wins).

ROS-free: the ament index is read as the files it is (``share/ament_index/resource_index/packages/<name>``),
so neither ``ament_index_python`` nor a sourced ROS is needed.
"""
from __future__ import annotations

import os
import sysconfig
from pathlib import Path

__all__ = ["PACKAGE", "share_dirs", "data_dirs", "builtin_files"]

PACKAGE = "catheter_sim_ros"
_HERE = Path(__file__).resolve().parent
#: The file that marks a checkout (or an editable install) rather than an installed copy.
_SOURCE_MARKER = "package.xml"


def _ament_share_dirs() -> list[Path]:
    """``<prefix>/share/catheter_sim_ros`` for each ament prefix that registers the package."""
    out = []
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix and (Path(prefix) / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file():
            out.append(Path(prefix) / "share" / PACKAGE)
    return out


def share_dirs() -> list[Path]:
    """Package data roots, most specific first, existing and without repeats.

    The source tree (``<checkout>`` itself, holding ``config/``) comes first when this module runs from one,
    then the share directory of the prefix this module is installed under, then the ament index, then the
    interpreter's data directories (``sys.prefix``-like schemes, for installs whose module and data landed in
    different prefixes).
    """
    candidates = []
    if (_HERE.parent / _SOURCE_MARKER).is_file() and (_HERE.parent / "config").is_dir():
        candidates.append(_HERE.parent)                     # checkout / editable install
    # <prefix>/lib/pythonX.Y/site-packages/catheter_sim_ros -> <prefix>
    if len(_HERE.parents) >= 4:
        candidates.append(_HERE.parents[3] / "share" / PACKAGE)
    candidates += _ament_share_dirs()
    for scheme in sorted(sysconfig.get_scheme_names()):
        try:
            candidates.append(Path(sysconfig.get_path("data", scheme)) / "share" / PACKAGE)
        except KeyError:
            continue
    out, seen = [], set()
    for c in candidates:
        try:
            key = c.resolve()
        except OSError:
            continue
        if key in seen or not c.is_dir():
            continue
        seen.add(key)
        out.append(c)
    return out


def data_dirs(*relative: str) -> list[Path]:
    """Existing ``<root>/<relative>`` directories for every root of :func:`share_dirs`."""
    return [root.joinpath(*relative) for root in share_dirs() if root.joinpath(*relative).is_dir()]


def builtin_files(folder: str, suffixes=(".yaml", ".yml"), env: str | None = None) -> dict[str, Path]:
    """Built-in data files by name (stem) in ``config/<folder>``; directories in ``$env`` come first.

    The first directory that holds a name wins, so a user's directory can override a built-in file.
    """
    dirs = []
    if env and os.environ.get(env):
        dirs += [Path(p) for p in os.environ[env].split(os.pathsep) if p and Path(p).is_dir()]
    dirs += data_dirs("config", folder)
    out: dict[str, Path] = {}
    for d in dirs:
        for f in sorted(d.iterdir()):
            if f.suffix in suffixes and f.is_file():
                out.setdefault(f.stem, f)
    return out
