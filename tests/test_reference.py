"""docs/reference.md is generated from the docstrings (jaxgran.reference):
it must be the page the code generates now."""

from pathlib import Path

from jaxgran import reference


def test_reference_page_is_current():
    page = Path(__file__).resolve().parents[1] / "docs" / "reference.md"
    assert page.read_text() == reference.render(), (
        "docs/reference.md is out of date: python -m jaxgran.reference > docs/reference.md")


def test_every_public_module_is_in_it():
    text = reference.render()
    for name in reference.modules():
        assert f"## `{name}`" in text
    assert "jaxgran.model.step" in reference.modules() and "jaxgran._version" not in reference.modules()
