"""Where the graph's DDS traffic may go: loopback only unless a stand opts in to its LAN (no rclpy).

Fast DDS 2.14 (the wheels') reads the XML profile named by ``FASTRTPS_DEFAULT_PROFILES_FILE``;
``FASTDDS_DEFAULT_PROFILES_FILE`` is set too for newer Fast DDS. ``ROS_AUTOMATIC_DISCOVERY_RANGE``
must then be SYSTEM_DEFAULT: with LOCALHOST, rmw_fastrtps adds its own transports and the nodes'
sockets bind 0.0.0.0 and the machine's address again (seen with ``ss -ulpn``). There is no SROS2:
the wheels' Fast DDS has no security plugins, so loopback is the only protection of the motor path.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

PROFILE_NAME = "fastdds_localhost.xml"
_PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def profile_path() -> Path:
    """The loopback profile: the workspace's config/ (source tree) or the installed share folder."""
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent / "config" / PROFILE_NAME
        if candidate.is_file():
            return candidate
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        candidate = Path(prefix) / "share" / "sea_common" / PROFILE_NAME
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"{PROFILE_NAME} not found in config/ above {here} nor in any share/sea_common")


def dds_env(lan: bool = False, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment variables the graph's processes get.

    Args:
        lan: the stand's explicit opt-in: Fast DDS's defaults (every interface, discovery on the
            subnet). Anyone on that network can then publish /current_cmd's type and call the services.
        base: the present environment (os.environ by default); a profile already set there is kept.
    """
    env = dict(os.environ if base is None else base)
    if lan:
        for var in _PROFILE_VARS:
            env.pop(var, None)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        return env
    path = next((env[v] for v in _PROFILE_VARS if env.get(v)), None) or str(profile_path())
    for var in _PROFILE_VARS:
        env[var] = path
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
    return env
