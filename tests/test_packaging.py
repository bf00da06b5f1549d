"""The package list in pyproject.toml covers every subpackage, and the data table ships."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_listed():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    found = {".".join(p.relative_to(ROOT).parts) for p in (ROOT / "vgnav").rglob("*")
             if p.is_dir() and p.name != "__pycache__" and any(p.glob("*.py"))}
    found.add("vgnav")
    assert found - listed == set(), "add these to [tool.setuptools] packages"
    assert cfg["package-dir"]["vgnav._data"] == "data"
    assert (ROOT / "data" / "afrc_helipad.csv").is_file()
