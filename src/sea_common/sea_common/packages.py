"""Installed packages on AMENT_PREFIX_PATH: executables (`ros2 run`), parameter files, shared files, type hashes."""

from __future__ import annotations

import json
import os
from pathlib import Path


class PackageError(LookupError):
    """A package, executable or file that is not installed; the message says which."""


def prefixes() -> list[Path]:
    """The install prefixes, in AMENT_PREFIX_PATH order (first wins, as in ament_index)."""
    return [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]


def package_prefix(package: str) -> Path:
    """The prefix that holds `package`, by its ament resource index marker.

    Raises:
        PackageError: No prefix on AMENT_PREFIX_PATH has the package.
    """
    for prefix in prefixes():
        if (prefix / "share" / "ament_index" / "resource_index" / "packages" / package).is_file():
            return prefix
    raise PackageError(f"Package '{package}' not found")


def find_executable(package: str, executable: str) -> Path:
    """<prefix>/lib/<package>/<executable>, as `ros2 run` finds it.

    Raises:
        PackageError: Unknown package, or no such executable in it (the message lists those it has).
    """
    lib = package_prefix(package) / "lib" / package
    candidate = lib / executable
    if candidate.is_file() and os.access(candidate, os.X_OK):
        return candidate
    have = sorted(p.name for p in lib.iterdir() if p.is_file() and os.access(p, os.X_OK)) \
        if lib.is_dir() else []
    listing = f" (it has: {', '.join(have)})" if have else ""
    raise PackageError(f"No executable found: '{executable}' in package '{package}'{listing}")


def share_file(package: str, relative: str) -> Path:
    """<prefix>/share/<package>/<relative>.

    Raises:
        PackageError: The package or the file is not installed.
    """
    path = package_prefix(package) / "share" / package / relative
    if not path.is_file():
        raise PackageError(f"{relative} is not installed in package '{package}' ({path} missing)")
    return path


# The package that installs each parameter file of config/ (its setup.py's data_files).
CONFIG_OWNERS = {
    "sim.yaml": "sea_sim",
    "driver.yaml": "sea_driver",
    "safety.yaml": "sea_safety",
    "agent.yaml": "sea_agent",
    "pid_tuned.yaml": "sea_agent",  # written by tune-pid
    "pid_dob.yaml": "sea_agent",  # written by tune-pid --controller dob
    "recorder.yaml": "sea_data",
}
# A folder of parameter files that replaces the installed ones (the bring-up's --config-dir sets it).
CONFIG_DIR_ENV = "SEA_CONFIG_DIR"


def config_file(name: str, config_dir: Path | None = None) -> Path:
    """The parameter file ``name`` (e.g. "agent.yaml"): the one way every node and tool finds it.

    ``config_dir`` if given (the file must be there), else ``$SEA_CONFIG_DIR/name`` if that file exists,
    else the installed copy in the share folder of the package that owns it (CONFIG_OWNERS). A
    `--symlink-install` build links that copy to the workspace's config/, so edits there apply without a
    rebuild.

    Raises:
        PackageError: The file is not there; the message says where it was looked for.
    """
    if config_dir is not None:
        path = config_dir / name
        if not path.is_file():
            raise PackageError(f"parameter file {path} not found")
        return path
    override = Path(os.environ.get(CONFIG_DIR_ENV, "")) / name if os.environ.get(CONFIG_DIR_ENV) else None
    if override is not None and override.is_file():
        return override
    owner = CONFIG_OWNERS.get(name)
    if owner is None:
        raise PackageError(f"parameter file {name}: not one of {', '.join(CONFIG_OWNERS)}")
    try:
        return share_file(owner, f"config/{name}")
    except PackageError as exc:
        raise PackageError(f"parameter file {name} not found: {exc}; set {CONFIG_DIR_ENV} or build the "
                           "workspace (make setup) and source install/setup.bash") from None


def installed_type_hash(type_name: str) -> str | None:
    """RIHS01 hash of an installed interface type ('pkg/msg/Name'), from its generated .json.

    Returns None where the package or the description file is not found.
    """
    parts = type_name.split("/")
    if len(parts) != 3:
        return None
    package, kind, name = parts
    try:
        path = share_file(package, f"{kind}/{name}.json")
        hashes = json.loads(path.read_text())["type_hashes"]
    except (PackageError, OSError, ValueError, KeyError, TypeError):
        return None
    for entry in hashes:
        if isinstance(entry, dict) and entry.get("type_name") == type_name:
            return str(entry.get("hash_string")) or None
    return None
