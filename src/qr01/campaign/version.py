"""Which qr01 code ran a campaign: the package version and, in a git checkout, the commit.

Both go into ``campaign.json``; a resume with other code is refused unless asked for, since
its rows would mix results of two versions. The commit is read from the files under
``.git`` (a checkout or a worktree, loose or packed refs): nothing is spawned, and a copy
installed outside a repository simply has none. Uncommitted changes are not seen.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

_SHA = re.compile(r"[0-9a-f]{40}|[0-9a-f]{64}")  # SHA-1 or SHA-256 repositories


@dataclass(frozen=True)
class CodeVersion:
    """The code of one run: ``version`` (qr01's) and ``git_commit``; None where unknown
    (a ``campaign.json`` written before they were recorded, a copy outside git)."""

    version: str | None
    git_commit: str | None

    def to_json(self) -> dict[str, Any]:
        """The ``campaign.json`` entry."""
        return {"qr01_version": self.version, "git_commit": self.git_commit}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CodeVersion:
        """Inverse of :meth:`to_json`."""
        return cls(d.get("qr01_version"), d.get("git_commit"))

    def __str__(self) -> str:
        if self.version is None and self.git_commit is None:
            return "an unknown qr01 version"
        commit = f" (commit {self.git_commit[:12]})" if self.git_commit else ""
        return f"qr01 {self.version or '(unknown version)'}{commit}"


def _package_version() -> str:
    try:
        return metadata.version("qr01")
    except metadata.PackageNotFoundError:  # run from a source tree that is not installed
        from qr01 import __version__

        return __version__


def _git_dir(root: Path) -> Path | None:
    dot = root / ".git"
    if dot.is_dir():
        return dot
    if dot.is_file():  # a worktree (or submodule): "gitdir: PATH"
        text = dot.read_text().strip()
        if text.startswith("gitdir:"):
            p = Path(text.removeprefix("gitdir:").strip())
            return p if p.is_absolute() else (root / p).resolve()
    return None


def _resolve_ref(git_dir: Path, ref: str) -> str | None:
    common = git_dir
    if (git_dir / "commondir").is_file():  # a worktree keeps its branches in the main repo
        common = (git_dir / (git_dir / "commondir").read_text().strip()).resolve()
    for base in (git_dir, common):
        if (base / ref).is_file():
            return (base / ref).read_text().strip()
    packed = common / "packed-refs"
    if packed.is_file():
        for line in packed.read_text().splitlines():
            sha, _, name = line.partition(" ")
            if name.strip() == ref:
                return sha
    return None


def git_commit(root: Path) -> str | None:
    """The commit checked out in the repository at ``root`` (None if it is none)."""
    try:
        git_dir = _git_dir(root)
        if git_dir is None:
            return None
        head = (git_dir / "HEAD").read_text().strip()
        sha = (
            _resolve_ref(git_dir, head.removeprefix("ref:").strip())
            if head.startswith("ref:")
            else head
        )
    except (OSError, UnicodeDecodeError):
        return None
    return sha if sha is not None and _SHA.fullmatch(sha) else None


def _source_root() -> Path | None:
    """The checkout qr01 is imported from (``ROOT/src/qr01``), None for an installed copy:
    a site-packages inside someone's repository must not report that repository's commit."""
    import qr01

    root = Path(qr01.__file__).resolve().parents[2]
    return root if (root / "pyproject.toml").is_file() else None


def current_code() -> CodeVersion:
    """The code running now."""
    root = _source_root()
    return CodeVersion(_package_version(), None if root is None else git_commit(root))
