"""What produced a result: the code's git commit and the versions of the packages it ran on."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

#: Packages whose versions go into every episode's provenance.
PROVENANCE_PACKAGES = ("numpy", "scipy", "torch", "highway-env", "gymnasium", "casadi", "matplotlib")
#: Seconds a git query may take before the version is reported as unknown.
GIT_TIMEOUT_S = 10


def code_version() -> str | None:
    """The git commit of this checkout (+"-dirty" with local changes), or None outside git."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=GIT_TIMEOUT_S, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=GIT_TIMEOUT_S).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("-dirty" if dirty else "")


def package_versions() -> dict[str, str | None]:
    """{package: version or None if not installed} for PROVENANCE_PACKAGES, plus "python"."""
    from importlib import metadata

    out: dict[str, str | None] = {}
    for name in PROVENANCE_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    out["python"] = sys.version.split()[0]
    return out
