"""Lay out build/typecheck/pluto/ as symlinks mirroring the installed package.

mypy does not follow setuptools' ``package-dir`` mapping (the editable install
resolves it with an import hook), so without this tree every ``pluto.runtime``
import would be silently typed ``Any``. The mapping is read from pyproject.toml,
so the tree never disagrees with the install.
"""

from __future__ import annotations

import shutil
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    mapping: dict[str, str] = cfg["package-dir"]
    out = ROOT / "build" / "typecheck"
    shutil.rmtree(out, ignore_errors=True)
    for package in sorted(cfg["packages"], key=lambda p: p.count(".")):
        target = out.joinpath(*package.split("."))
        target.mkdir(parents=True, exist_ok=True)
        for src in sorted((ROOT / mapping[package]).glob("*.py")):
            (target / src.name).symlink_to(src)
    (out / "pluto" / "py.typed").touch()


if __name__ == "__main__":
    main()
