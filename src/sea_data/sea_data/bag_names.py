"""BagNames: the folder name of each new bag the recorder opens (episode_<NNNNN>, between_<NNNNN>)."""

from __future__ import annotations

import re
from pathlib import Path


class BagNames:
    """Names new bags in one bags folder, never one that exists there.

    An episode's bag is named by its number, episode_<NNNNN>; when that name is taken (the episode
    run again under its number, or begun again by a restarted recorder) the bag is episode_<NNNNN>_<k>
    with the smallest free k. Between bags are numbered on from the highest between_<NNNNN> on disk, so
    that a restarted recorder continues the sequence.
    """

    def __init__(self, bags_dir: Path) -> None:
        self.bags_dir = bags_dir
        self._between_seq = self._next_between_seq()

    def episode(self, episode: int) -> str:
        """The name of the bag of this episode number."""
        return self._free(f"episode_{episode:05d}")

    def between(self) -> str:
        """The name of the next between bag (the number is used up even if the bag fails to open)."""
        name = self._free(f"between_{self._between_seq:05d}")
        self._between_seq += 1
        return name

    def _free(self, name: str) -> str:
        if not (self.bags_dir / name).exists():
            return name
        k = 1
        while (self.bags_dir / f"{name}_{k}").exists():
            k += 1
        return f"{name}_{k}"

    def _next_between_seq(self) -> int:
        seqs = [int(m.group(1)) for p in self.bags_dir.glob("between_*")
                if (m := re.match(r"between_(\d+)", p.name))]
        return max(seqs, default=-1) + 1
