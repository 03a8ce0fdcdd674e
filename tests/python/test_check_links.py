"""tests/check_links.py, the test command's link stage: it names each broken relative link and
anchor, and passes the links that resolve."""

import importlib.util
from pathlib import Path

_spec = importlib.util.spec_from_file_location(
    "check_links", Path(__file__).resolve().parent.parent / "check_links.py"
)
check_links = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(check_links)


def test_broken_files_and_anchors_are_named_and_good_ones_pass(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "other.md").write_text("# Other page\n## The `x` part\n")
    (tmp_path / "src.rs").write_text("")
    page = tmp_path / "page.md"
    page.write_text(
        "# Title\n"
        "## A heading\n"
        "## A heading\n"
        "[ok](#a-heading) [ok2](#a-heading-1) [ok3](docs/other.md#the-x-part) [ok4](src.rs)\n"
        "[web](https://example.invalid/x) `[code](gone.md)`\n"
        "```\n[fenced](gone.md)\n```\n"
        "[gone](gone.rs) [bad anchor](docs/other.md#nope) [self](#nothing)\n"
    )
    errors = check_links.check(page)
    assert len(errors) == 3, errors
    assert errors[0].endswith(":9: gone.rs: no such file"), errors
    assert "docs/other.md#nope: no heading with anchor #nope" in errors[1], errors
    assert "#nothing: no heading with anchor #nothing" in errors[2], errors


def test_the_repository_docs_have_no_broken_links():
    assert check_links.main([]) == 0
