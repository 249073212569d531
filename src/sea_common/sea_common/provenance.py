"""Provenance of a run and of its bags: the git revision of the code and a hash of the configuration."""

from __future__ import annotations

import hashlib
import subprocess
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

HASH_DIGITS = 16


def git_revision(where: Path | None = None) -> str:
    """Commit of the source tree this code runs from (with "-dirty" if modified), or "unknown"."""
    cwd = where or Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if not rev:
        return "unknown"
    return f"{rev}-dirty" if dirty else rev


def config_hash(config: Mapping[str, Any]) -> str:
    """First 16 hex digits of the SHA-256 of the configuration as canonical YAML (keys sorted)."""
    text = yaml.safe_dump(dict(config), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:HASH_DIGITS]


def config_files_hash(files: Iterable[Path]) -> str:
    """config_hash of parameter files, by file name and content."""
    return config_hash({path.name: path.read_text() for path in files})
