"""The README documents what the config holds, and points only inside the repository."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def _knob_table() -> str:
    start = README.index("## Knobs")
    return README[start:README.index("\n## ", start + 1)]


def test_every_top_level_knob_and_config_group_is_in_the_knobs_table():
    config = yaml.safe_load((REPO / "src" / "roboicl_conf" / "config.yaml").read_text())
    groups = {next(iter(d)).replace("optional ", "") for d in config["defaults"] if isinstance(d, dict)}
    knobs = (set(config) - {"defaults", "hydra"}) | groups
    documented = set(re.findall(r"`([a-z_]+)[`.=]", _knob_table()))
    assert knobs - documented == set(), f"knobs missing from the README table: {sorted(knobs - documented)}"


def test_every_option_of_a_nested_knob_is_in_the_table():
    config = yaml.safe_load((REPO / "src" / "roboicl_conf" / "config.yaml").read_text())
    table = _knob_table()
    for parent in ("budget", "export"):
        for key in config[parent]:
            assert f"`{parent}.{key}`" in table, f"{parent}.{key} is not in the README knobs table"


def test_readme_and_docs_links_resolve_inside_the_repository():
    for doc in [REPO / "README.md", *(REPO / "docs").glob("*.md")]:
        text = doc.read_text()
        assert "../shared" not in text, f"{doc.name} points outside the repository"
        for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
            if target.startswith(("http://", "https://", "mailto:")):
                continue
            assert (doc.parent / target).exists(), f"{doc.name} links {target}, which is not in the repository"


def test_every_task_is_listed_with_its_category_and_step_limit():
    from roboicl_core import plugins

    start = README.index("## Tasks")
    table = README[start:README.index("\n## ", start + 1)]
    registry = plugins.registry()
    for embodiment in ("franka", "bimanual"):
        for task in registry.tasks_for(embodiment):
            row = f"| `{embodiment}` | `{task.name}` | {task.category} | {task.step_limit} |"
            assert row in table, f"README's task table lacks or misstates {embodiment}/{task.name}: {row}"


def test_nothing_points_at_documents_outside_the_repository():
    """The design and reference notes the project was built from are not in a clone or a wheel."""
    outside = ("../shared", "REFERENCE_SPEC", "STACK_FACTS", "DESIGN.md", "ANCHORS.md", "STYLE.md")
    for path in [REPO / "README.md", *(REPO / "docs").glob("*.md"), *(REPO / "src").rglob("*.py"),
                 *(REPO / "src").rglob("*.yaml"), *(REPO / "examples").rglob("*.md")]:
        text = path.read_text(encoding="utf-8")
        found = [name for name in outside if name in text]
        assert not found, f"{path.relative_to(REPO)} points at {found}, which no clone contains"
