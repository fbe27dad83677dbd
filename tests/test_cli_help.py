"""The command line explains itself: every option has help and shows its default,
every subcommand a description; a pattern, plugin or route that matches nothing says
so, and how to find what does."""

import argparse

import pytest

from bench.cli import _every_parser, build_parser, main

LONG_NAME_PLUGIN = '''
import numpy as np
from bench.matching import MatchResult, Matcher
from bench.registry import register

@register("matcher", "zz-a-matcher-with-a-rather-long-name")
class Long(Matcher):
    description = "toy plugin with a long name"
    default_conf = {}

    def _match(self, img1, img2):
        return MatchResult.from_point_matches(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, bool))
'''


def test_every_option_has_help_and_every_subcommand_a_description():
    missing = []
    for parser in _every_parser(build_parser()):
        if not parser.description:
            missing.append(f"{parser.prog}: no description")
        missing += [f"{parser.prog} {'/'.join(a.option_strings) or a.dest}: no help" for a in parser._actions
                    if not a.help and not isinstance(a, argparse._SubParsersAction)]
    assert not missing, "\n".join(missing)


def test_help_shows_defaults_once(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: orb)" in text and "(default: results)" in text and "(default: 0)" in text
    assert "(default: None)" not in text and "(default: False)" not in text
    assert text.count("default 600") == 1  # --pair-timeout says it in its own words, not twice


def test_list_of_nothing_says_so_and_suggests(capsys):
    assert main(["list", "orbb"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""  # no empty headings
    assert "matches 'orbb'. Did you mean: orb?" in captured.err


def test_list_columns_fit_long_names(tmp_path, capsys):
    plugin = tmp_path / "long_name.py"
    plugin.write_text(LONG_NAME_PLUGIN)
    assert main(["list", "--plugin", str(plugin), "z*"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "Matchers"  # no empty sections before it, none after
    assert not any(line in ("Transforms", "Dataset kinds", "Datasets (specs)") for line in lines)
    name_line, flags_line = lines[1], lines[2]
    start = name_line.index("toy plugin")
    assert name_line[:start].rstrip() == "  zz-a-matcher-with-a-rather-long-name"
    assert flags_line.index("[") == start  # the flags line up under the description


def test_missing_plugin_module_is_one_line_and_exit_2(capsys):
    assert main(["list", "--plugin", "missing_module_for_a_test"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "plugin module 'missing_module_for_a_test' cannot be imported" in err


@pytest.mark.parametrize(("route", "frame", "message"), [
    ("route9", "1", "lists no route 'route9'; its routes are route0, route1"),
    ("5", "1", "lists no route '5'"),
    ("route0", "99", "--frame 99: "),
])
def test_data_show_refuses_what_the_spec_does_not_list(tmp_path, capsys, monkeypatch, route, frame, message):
    monkeypatch.setenv("BENCH_CACHE", str(tmp_path / "cache"))
    assert main(["data", "show", "synth-tiny", "--route", route, "--frame", frame, "--out",
                 str(tmp_path / "s.png")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "cache").exists() and not (tmp_path / "s.png").exists()  # nothing rendered
