"""A rosbags typestore of ROS 2 Jazzy with sea_msgs registered from the package's own files."""

from __future__ import annotations

import functools
import re
from pathlib import Path
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from sea_data.format import BagError

# ---- typestore ------------------------------------------------------------------


def sea_msgs_share() -> Path:
    """Folder holding sea_msgs' msg/ and srv/ definitions.

    The installed share folder (ament index) comes first, so that the definitions are
    those the running graph was built with; the source tree is the fallback for use
    without a sourced workspace.

    Raises:
        BagError: neither is found.
    """
    try:
        from ament_index_python.packages import (  # optional outside a ROS shell
            PackageNotFoundError,
            get_package_share_directory,
        )

        try:
            share = Path(get_package_share_directory("sea_msgs"))
            if (share / "msg").is_dir():
                return share
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    source = Path(__file__).resolve().parents[2] / "sea_msgs"
    if (source / "msg").is_dir():
        return source
    raise BagError("sea_msgs definitions not found: source install/setup.bash (or build the workspace)")


def _srv_types(text: str, name: str) -> dict[str, Any]:
    """Request and response types of a .srv file, as rosbags type definitions."""
    parts = re.split(r"^---\s*$", text, maxsplit=1, flags=re.MULTILINE)
    if len(parts) != 2:
        raise BagError(f"{name}.srv: no '---' line between request and response")
    types: dict[str, Any] = {}
    types.update(get_types_from_msg(parts[0], f"{name}_Request"))
    types.update(get_types_from_msg(parts[1], f"{name}_Response"))
    # rosbags files any parsed .msg text under <pkg>/msg/ (giving "sea_msgs/srv/msg/Rearm_Request");
    # ROS names service parts <pkg>/srv/<Name>_Request.
    return {key.replace("/srv/msg/", "/srv/"): value for key, value in types.items()}


def make_typestore(share: Path | None = None) -> Typestore:
    """A ROS 2 Jazzy typestore with every sea_msgs message and service type registered.

    Args:
        share: folder with msg/*.msg and srv/*.srv; default: sea_msgs_share().

    Returns:
        A new typestore (callers may register more types in it).
    """
    share = share or sea_msgs_share()
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for path in sorted((share / "msg").glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"sea_msgs/msg/{path.stem}"))
    for path in sorted((share / "srv").glob("*.srv")):
        types.update(_srv_types(path.read_text(), f"sea_msgs/srv/{path.stem}"))
    if not types:
        raise BagError(f"no .msg files under {share / 'msg'}")
    store.register(types)
    return store


@functools.cache
def default_typestore() -> Typestore:
    """The process-wide typestore of make_typestore() (built once; treat as read-only)."""
    return make_typestore()
