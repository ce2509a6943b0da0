"""The files a research user expects beside the code: the license pyproject names, and a
citation of the kit and of the paper that agrees with the package and the README."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_the_license_file_is_the_license_pyproject_names():
    assert PROJECT["license"] == "MIT"
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n")
    assert "Permission is hereby granted, free of charge" in text
    assert "[LICENSE](LICENSE)" in (ROOT / "README.md").read_text()


def test_the_citation_file_cites_this_version_and_the_papers_doi():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    for key in ("cff-version", "message", "title", "authors", "version", "license"):
        assert key in cff, key
    assert cff["cff-version"] == "1.2.0"
    assert cff["version"] == PROJECT["version"] and cff["license"] == PROJECT["license"]
    (paper,) = cff["references"]
    assert paper["type"] == "article" and paper["year"] == 2012
    assert [a["family-names"] for a in paper["authors"]][0] == "Vallés Miquel"
    assert re.fullmatch(r"10\.\d{4,}/\S+", paper["doi"])
    readme = (ROOT / "README.md").read_text()
    assert f"doi:{paper['doi']}" in readme and "[CITATION.cff](CITATION.cff)" in readme
    assert f"{paper['volume']}({paper['issue']}):{paper['start']}-{paper['end']}" in readme


def test_the_install_compiles_what_compare_would():
    """make venv's warm-up (experiments.warm_kernels) calls every kernel prs3 compare's first
    seconds compiled on a fresh cache (measured: the dynamic model's terms, the step that
    measures apart), so none is left to compile silently later."""
    import subprocess
    import sys

    code = ("import experiments.warm_kernels as w; w.warm(); "
            "from prs3_env.envs import kernel; from prs3_env.robot.dynamics import kernel as d; "
            "print(len(kernel.measure_rows.signatures), len(kernel.step_rows.signatures), "
            "len(d.terms_kernel.signatures))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert all(int(n) >= 1 for n in out), out
