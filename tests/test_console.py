"""Static checks of the operator console (web/): it loads nothing from other hosts, names the unit of
every numeric column, sends its commands as source "console", and its step box keeps to the API's
bound.  The console's behaviour in a browser is in tests/test_browser.py."""

from __future__ import annotations

import re
from html.parser import HTMLParser

from server.api import WEB_DIR
from server.models import MAX_STEP_COUNT


class Headers(HTMLParser):
    """The text of each <th> of the aircraft table, with its class."""

    def __init__(self) -> None:
        super().__init__()
        self.inside, self.table, self.headers = False, False, []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        attributes = dict(attrs)
        if tag == "table":
            self.table = attributes.get("id") == "aircraft-table"
        if self.table and tag == "th":
            self.inside = True
            self.headers.append([attributes.get("class") or "", ""])

    def handle_endtag(self, tag: str) -> None:
        if tag == "th":
            self.inside = False
        if tag == "table":
            self.table = False

    def handle_data(self, data: str) -> None:
        if self.inside:
            self.headers[-1][1] += data


def test_console_loads_nothing_from_other_hosts() -> None:
    for name in ("index.html", "app.js", "style.css"):
        text = (WEB_DIR / name).read_text(encoding="utf-8")
        assert not re.search(r"""(src|href)\s*=\s*["']https?://""", text), name
        assert "cdn." not in text, name


def test_every_numeric_column_names_its_unit() -> None:
    parser = Headers()
    parser.feed((WEB_DIR / "index.html").read_text(encoding="utf-8"))
    numeric = [text.split() for cls, text in parser.headers if "num" in cls]
    assert len(numeric) == 3
    assert all(words[-1].startswith("[") and words[-1].endswith("]") for words in numeric), numeric


def test_commands_are_sent_as_the_console() -> None:
    app = (WEB_DIR / "app.js").read_text(encoding="utf-8")
    assert 'SOURCE_HEADER = "X-NFATC-Source"' in app and 'init.headers[SOURCE_HEADER] = "console"' in app
    assert f"MAX_STEP_COUNT = {MAX_STEP_COUNT}" in app
    assert f'max="{MAX_STEP_COUNT}"' in (WEB_DIR / "index.html").read_text(encoding="utf-8")
