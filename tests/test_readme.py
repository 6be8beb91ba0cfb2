"""The README's verb table lists every verb of the command line, and only those."""

from __future__ import annotations

import re
from pathlib import Path

from stars.cli import VERBS

README = Path(__file__).resolve().parents[1] / "README.md"


def test_verb_table_matches_the_cli():
    text = README.read_text()
    section = text[text.index("## Command line"):]
    section = section[:section.index("\n## ", 1)]
    listed = set(re.findall(r"^\| `stars (\w[\w-]*)", section, flags=re.M))
    assert listed == set(VERBS)
