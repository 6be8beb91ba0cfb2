"""Every option of every verb states its default in `--help` (or is required)."""

from __future__ import annotations

import argparse

import pytest

from stars.cli import VERBS, build_parser


def _parsers():
    import importlib

    _, subs = build_parser()
    for verb, (module, _) in VERBS.items():
        p = subs[verb]
        importlib.import_module(module).add_arguments(p)
        nested = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        if nested:
            for name, q in nested[0].choices.items():
                yield f"{verb} {name}", q
        else:
            yield verb, p


@pytest.mark.parametrize("verb, parser", list(_parsers()), ids=lambda x: x if isinstance(x, str) else "")
def test_every_option_states_its_default(verb, parser):
    text = " ".join(parser.format_help().split())
    for a in parser._actions:
        if not a.option_strings or a.required or isinstance(a, argparse._HelpAction) or a.help == argparse.SUPPRESS:
            continue
        line = " ".join(parser._get_formatter()._expand_help(a).split()) if a.help else ""
        assert "default" in line.lower(), f"stars {verb} {a.option_strings[0]}: no default in {line!r}"
        assert line[:30] in text
