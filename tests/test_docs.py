"""The documents name only what exists: every repository path, markdown link and dotted
module name in README.md, benchmarks/README.md and docs/*.md is there in the tree."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", ROOT / "benchmarks" / "README.md",
         *sorted((ROOT / "docs").glob("*.md"))]
TOP = ("controller", "sim", "bridge", "benchmarks", "tests", "configs", "docs")
PATH = re.compile(r"(?<![\w./-])((?:" + "|".join(TOP) + r")/[\w./*{},-]*[\w/])")
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
MODULE = re.compile(r"(?<![\w./])((?:controller|sim|bridge|benchmarks)(?:\.\w+)+)")


def _config_names() -> set[str]:
    """Section and key names of docs/configuration.md (``controller.K2`` is a key, not a
    module)."""
    text = (ROOT / "docs" / "configuration.md").read_text(encoding="utf-8")
    return set(re.findall(r"`\[?([\w.]+)\]?`", text))


def _is_module(name: str) -> bool:
    parts = name.split(".")
    return any((ROOT.joinpath(*parts[:k]).with_suffix(".py")).is_file()
               or (ROOT.joinpath(*parts[:k]) / "__init__.py").is_file()
               for k in range(len(parts), 1, -1))


def stale_names(pages=PAGES) -> list[str]:
    keys = _config_names()
    bad = []
    for page in pages:
        text = page.read_text(encoding="utf-8")
        for m in PATH.finditer(text):
            p = m.group(1).rstrip(".,")
            if not any(c in p for c in "*{}") and not (ROOT / p).exists():
                bad.append(f"{page.name}: {p}")
        for m in LINK.finditer(text):
            target = m.group(1)
            if not target.startswith(("http://", "https://")) and \
                    not (page.parent / target).exists():
                bad.append(f"{page.name}: link {target}")
        for m in MODULE.finditer(text):
            name = m.group(1)
            rest = name.split(".", 1)[1]
            if not _is_module(name) and not {name, rest, rest.split(".")[0]} & keys:
                bad.append(f"{page.name}: module {name}")
    return sorted(set(bad))


def test_every_path_link_and_module_the_docs_name_exists():
    assert stale_names() == []


def test_the_check_catches_a_stale_name(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("See `bridge/cli.py`, [x](missing.md) and `bridge.daemon_loop`; "
                    "`controller.K2` is a key and `bridge/cli/main.py` is there.\n")
    assert stale_names([page]) == ["page.md: bridge/cli.py", "page.md: link missing.md",
                                   "page.md: module bridge.daemon_loop"]
