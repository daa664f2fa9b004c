"""The documentation site (mkdocs.yml) builds with warnings as errors.

``mkdocs build --strict`` fails on any warning: a broken link or image in docs/*.md, a page
left out of the nav, a numpy docstring that griffe cannot parse (a parameter that is not in
the signature, an empty section, ...). The reference pages must then carry the public API.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mkdocs", reason="the docs tools (mkdocs, the dev extra) are not installed")
pytest.importorskip("mkdocstrings", reason="mkdocstrings (the dev extra) is not installed")
pytest.importorskip("mkdocstrings_handlers.python", reason="mkdocstrings-python is not installed")
pytest.importorskip("material", reason="mkdocs-material (the dev extra) is not installed")

ROOT = Path(__file__).resolve().parent.parent

# reference page -> identifiers (HTML anchors) it must document
EXPECTED = {
    "api.html": ["brachiation_cosim.api.run_simulation", "brachiation_cosim.api.RunOutcome"],
    "model.html": ["brachiation_cosim.model.RobotParameters"],
    "cosim.html": ["brachiation_cosim.cosim.run_closed_loop"],
    "results.html": ["brachiation_cosim.results"],
    "config.html": ["brachiation_cosim.config.resolve_config"],
    "fmu.html": ["brachiation_cosim.fmu.build_fmu"],
    "controllers/grasp_window.html": [
        "brachiation_cosim.controllers.grasp_window.GraspWindowSettings"
    ],
    "controllers/paper_lmpc.html": ["brachiation_cosim.controllers.paper_lmpc.PaperLMPC"],
    "controllers/tuned.html": ["brachiation_cosim.controllers.tuned"],
    "controllers/estimation.html": ["brachiation_cosim.controllers.estimation"],
    "controllers/lmpc_core.html": ["brachiation_cosim.controllers.lmpc_core"],
    "controllers/base.html": ["brachiation_cosim.controllers.base.Controller"],
    "analysis/linear.html": ["brachiation_cosim.analysis.linear"],
    "campaign/runner.html": ["brachiation_cosim.campaign.runner.run_campaign"],
}


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The site built once with ``mkdocs build --strict`` into a temporary directory."""
    out = tmp_path_factory.mktemp("docs") / "site"
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    run = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet",
         "--config-file", str(ROOT / "mkdocs.yml"), "--site-dir", str(out)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, f"mkdocs build --strict failed:\n{run.stdout}\n{run.stderr}"
    return out


def test_strict_build_has_the_pages(site: Path) -> None:
    for page in sorted((ROOT / "docs").glob("*.md")):
        assert (site / page.with_suffix(".html").name).is_file(), page.name
    assert (site / "figures" / "tuned" / "xy.png").is_file()


@pytest.mark.parametrize("page", sorted(EXPECTED))
def test_reference_documents_the_api(site: Path, page: str) -> None:
    html = (site / "reference" / page).read_text(encoding="utf-8")
    for identifier in EXPECTED[page]:
        assert f'id="{identifier}"' in html, f"{identifier} is not documented in {page}"


def test_docstring_markup_is_rendered(site: Path) -> None:
    """No Sphinx role is left as raw text; cross-references become links."""
    raw_role = re.compile(r":(?:func|meth|class|mod|attr|data|obj|exc):(?:<code>|`)")
    for page in sorted((site / "reference").rglob("*.html")):
        text = page.read_text(encoding="utf-8")
        assert not raw_role.search(text), f"raw Sphinx role in {page.name}"
    api = (site / "reference" / "api.html").read_text(encoding="utf-8")
    # the package docstring's :func:`run_simulation`, resolved to its definition in api.py
    assert 'autorefs-internal" title="run_simulation (brachiation_cosim.api.run_simulation)"' in api

def test_site_fetches_nothing(site: Path) -> None:
    """The pages load no remote font, script or stylesheet."""
    remote = re.compile(r'<(?:script|link)\b[^>]*\b(?:src|href)="(?:https?:)?//', re.I)
    for page in site.rglob("*.html"):
        text = page.read_text(encoding="utf-8")
        assert not remote.search(text), f"{page.relative_to(site)} loads a remote asset"
