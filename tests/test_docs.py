"""The documentation site covers the package: every public module has its API page entry
(the site itself is built with ``mkdocs build --strict`` by ``make docs``)."""

import re

from test_layers import ROOT, package_modules


def test_every_public_module_is_on_an_api_page():
    documented = set()
    for page in (ROOT / "docs" / "api").glob("*.md"):
        documented |= set(re.findall(r"^::: (\S+)$", page.read_text(), flags=re.M))
    public = {
        name
        for name in package_modules()
        if not any(part.startswith("_") for part in name.split("."))
    }
    assert public - documented == set()
    assert documented - set(package_modules()) == set()  # no page names a module that is gone
