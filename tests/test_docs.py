"""Every reference to the design document points at docs/DESIGN.md and a section it has."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _sources() -> list[Path]:
    """Hand-written sources only: build outputs (docs/_build, docs/_generated, caches) are not
    read; executed notebooks there hold long base64 lines."""
    out = []
    for sub in ("merge_env", "predictors", "eval", "benchmarks", "notebooks", "docs"):
        out += [
            p for p in (ROOT / sub).rglob("*")
            if p.suffix in (".py", ".md", ".ipynb")
            and not any(part.startswith(("_build", "_generated", ".")) for part in p.relative_to(ROOT).parts)
        ]
    return [*out, ROOT / "README.md"]


def test_design_references_resolve() -> None:
    design = (ROOT / "docs" / "DESIGN.md").read_text()
    sections = set(re.findall(r"^## (\d+[a-z]?)\.", design, flags=re.M))
    assert {"2", "3", "4", "4a", "5", "6", "7", "8", "9", "10", "12"} <= sections
    n_refs = 0
    for path in _sources():
        text = path.read_text()
        for m in re.finditer(r"(\S{0,80})DESIGN\.md", text):
            if path.name == "CONTRACTS.md" and m.group(1).endswith("("):
                continue  # the relative link beside DESIGN.md
            assert m.group(1).endswith("docs/") or path.parent.name == "docs", f"{path}: {m.group(0)}"
        for m in re.finditer(r"DESIGN\.md\)?,?\s+(?:section\s+)?(\d+[a-z]?)\b", text):
            n_refs += 1
            assert m.group(1) in sections, f"{path}: section {m.group(1)} not in docs/DESIGN.md"
    assert n_refs >= 20
