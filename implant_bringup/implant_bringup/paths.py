"""Where the bringup's installed data lives: its share directory (configs, parameter files, shipped models).

A colcon install finds it through the ament index (``share/implant_bringup``); a pip (editable) install uses the
package's own folder, which holds the same files (``package.xml``, ``config/``, ``params/``, ``models``). Models
come from ``IMPLANT_MODELS`` when it is set, so an installed stack can run bundles kept anywhere.
"""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE = "implant_bringup"


def share_directory() -> Path:
    """implant_bringup's share directory.

    :raises FileNotFoundError: when neither the ament index nor the package's folder has it.
    """
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            return Path(get_package_share_directory(PACKAGE))
        except (PackageNotFoundError, OSError):  # not installed by colcon, or no AMENT_PREFIX_PATH at all
            pass
    except ImportError:
        pass
    source = Path(__file__).resolve().parent.parent
    if (source / "package.xml").is_file():
        return source
    raise FileNotFoundError(f"{PACKAGE}'s share directory was not found (not in the ament index, and "
                            f"{source} has no package.xml)")


def models_directory() -> Path:
    """The model bundles: ``$IMPLANT_MODELS``, else ``<share>/models``."""
    if os.environ.get("IMPLANT_MODELS"):
        return Path(os.environ["IMPLANT_MODELS"]).resolve()
    return share_directory() / "models"


def config_directory() -> Path:
    """The example run configurations (``config/*.yaml``)."""
    return share_directory() / "config"
