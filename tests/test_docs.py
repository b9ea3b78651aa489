"""The documentation: the mkdocs site builds strictly, and the README stays a short front door whose links resolve."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
README_MAX_LINES = 220
README_MAX_CHARS = 15_000

# [text](target) and ![alt](target); a target ends at whitespace or the closing parenthesis.
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
HEADING = re.compile(r"^#{1,6}\s+(.+?)\s*#*\s*$", re.MULTILINE)
FENCE = re.compile(r"^```.*?^```", re.MULTILINE | re.DOTALL)


def relative_links(markdown: str) -> list[str]:
    """Every link target of a markdown text that is not a URL, a mail address or a bare anchor (code blocks skipped)."""
    text = FENCE.sub("", markdown)
    targets = [match.group(1) for match in LINK.finditer(text)]
    return [t for t in targets if not re.match(r"^[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


def heading_anchor(heading: str) -> str:
    """The anchor GitHub and mkdocs' default toc give a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"`", "", heading).strip().lower()
    text = re.sub(r"[^\w\s-]", "", text)
    return re.sub(r"\s", "-", text)


def anchors_of(markdown: str) -> set[str]:
    """The heading anchors of a markdown file (code blocks skipped)."""
    return {heading_anchor(h) for h in HEADING.findall(FENCE.sub("", markdown))}


def test_relative_links_skip_urls_anchors_and_code() -> None:
    text = "[a](docs/x.md#y) ![p](docs/p.png) [u](https://e.org) [m](mailto:a@b) [h](#top)\n```\n[c](nowhere.md)\n```\n"
    assert relative_links(text) == ["docs/x.md#y", "docs/p.png"]
    assert heading_anchor("Attacks: the paper's Figure 4 for all 24 shipped agents") == (
        "attacks-the-papers-figure-4-for-all-24-shipped-agents"
    )
    assert anchors_of("# One\n```\n# not a heading\n```\n## Two `code`\n") == {"one", "two-code"}


def test_readme_is_short() -> None:
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= README_MAX_LINES, f"README.md has {len(text.splitlines())} lines"
    assert len(text) <= README_MAX_CHARS, f"README.md has {len(text)} characters"


def test_every_relative_link_in_the_readme_resolves() -> None:
    text = README.read_text(encoding="utf-8")
    links = relative_links(text)
    assert links, "README.md links to nothing"
    broken = []
    for link in links:
        path, _, anchor = link.partition("#")
        target = (ROOT / path).resolve()
        if not target.exists():
            broken.append(f"{link}: no such file")
        elif anchor and target.suffix == ".md" and anchor not in anchors_of(target.read_text(encoding="utf-8")):
            broken.append(f"{link}: no heading with anchor #{anchor}")
    assert not broken, "broken links in README.md:\n" + "\n".join(broken)


def test_mkdocs_site_builds_strictly(tmp_path: Path) -> None:
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml"), "-d", str(tmp_path)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, f"mkdocs build --strict failed:\n{result.stdout}\n{result.stderr}"
    index = (tmp_path / "index.html").read_text(encoding="utf-8")
    assert "environmental-state attacks and defenses" in index
    # The run histories next to the weights are part of the site.
    assert "RADIAL-PPO runs" in (tmp_path / "checkpoints" / "index.html").read_text(encoding="utf-8")
